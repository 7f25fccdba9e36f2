# The learner inside the cluster only (ClusterIP): workers connect to coma-learner:5555-5557, Prometheus
# scrapes the pod by its annotations. Never a NodePort or LoadBalancer: workers outside the cluster are not
# part of this recipe (docs/deploy.md).
apiVersion: v1
kind: Service
metadata:
  name: coma-learner
  namespace: coma
  labels:
    app.kubernetes.io/name: coma-dist
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: coma-dist
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: coma-dist
    app.kubernetes.io/component: learner
  ports:
    - name: episodes
      port: 5555
      targetPort: episodes
    - name: params
      port: 5556
      targetPort: params
    - name: control
      port: 5557
      targetPort: control
    - name: metrics
      port: 9100
      targetPort: metrics
