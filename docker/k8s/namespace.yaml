apiVersion: v1
kind: Namespace
metadata:
  name: coma
  labels:
    app.kubernetes.io/part-of: coma-dist
    # the pods meet the "restricted" Pod Security Standard
    pod-security.kubernetes.io/enforce: restricted
