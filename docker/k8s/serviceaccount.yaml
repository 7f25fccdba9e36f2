# The daemons never talk to the Kubernetes API: a service account of their own, with no token mounted.
apiVersion: v1
kind: ServiceAccount
metadata:
  name: coma
  namespace: coma
  labels:
    app.kubernetes.io/part-of: coma-dist
automountServiceAccountToken: false
