# Ingress rules for the namespace. Assumption: the cluster's Prometheus pods carry the label
# app.kubernetes.io/name=prometheus (in any namespace); change the two `prometheus` selectors if yours differ.
# Without a NetworkPolicy-enforcing CNI (Calico, Cilium, ...) these objects have no effect.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: default-deny-ingress
  namespace: coma
  labels:
    app.kubernetes.io/part-of: coma-dist
spec:
  podSelector: {}
  policyTypes: [Ingress]
---
# The learner's ZMQ ports from the workers only; its metrics port from Prometheus only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: coma-learner
  namespace: coma
  labels:
    app.kubernetes.io/part-of: coma-dist
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: coma-dist
      app.kubernetes.io/component: learner
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: coma-dist
              app.kubernetes.io/component: worker
      ports:
        - {protocol: TCP, port: 5555}
        - {protocol: TCP, port: 5556}
        - {protocol: TCP, port: 5557}
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - {protocol: TCP, port: 9100}
---
# The workers listen only for metrics: from Prometheus only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: coma-worker
  namespace: coma
  labels:
    app.kubernetes.io/part-of: coma-dist
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: coma-dist
      app.kubernetes.io/component: worker
  policyTypes: [Ingress]
  ingress:
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - {protocol: TCP, port: 9101}
