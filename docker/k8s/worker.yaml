# The workers: stateless, scale with `kubectl -n coma scale deployment/coma-worker --replicas=N`. They find
# the learner through its Service and reconnect by themselves when it restarts.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: coma-worker
  namespace: coma
  labels:
    app.kubernetes.io/name: coma-dist
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: coma-dist
spec:
  replicas: 4
  selector:
    matchLabels:
      app.kubernetes.io/name: coma-dist
      app.kubernetes.io/component: worker
  template:
    metadata:
      labels:
        app.kubernetes.io/name: coma-dist
        app.kubernetes.io/component: worker
        app.kubernetes.io/part-of: coma-dist
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9101"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: coma
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      initContainers:
        - name: numba-cache
          image: coma-dist:0.1.0
          imagePullPolicy: Always
          command: ["cp", "-a", "/var/cache/coma/numba/.", "/cache/numba/"]
          securityContext: &container-security
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            runAsUser: 10001
            runAsGroup: 10001
            capabilities:
              drop: [ALL]
            seccompProfile:
              type: RuntimeDefault
          resources:
            requests: {cpu: 100m, memory: 64Mi}
            limits: {cpu: 500m, memory: 256Mi}
          volumeMounts:
            - {name: numba-cache, mountPath: /cache/numba}
      containers:
        - name: worker
          image: coma-dist:0.1.0
          imagePullPolicy: Always
          command:
            - coma-worker
            - --learner
            - coma-learner
            - --server-key
            - /keys/server.key
            - --client-key
            - /keys/client.key_secret
            - --threads
            - "1"
            - --metrics-port
            - "9101"
            - --metrics-bind
            - 0.0.0.0
          env:
            - {name: NUMBA_CACHE_DIR, value: /cache/numba}
            - {name: MPLCONFIGDIR, value: /tmp/matplotlib}
            - {name: HOME, value: /tmp}
          ports:
            - {name: metrics, containerPort: 9101}
          livenessProbe:
            httpGet: {path: /healthz, port: metrics}
            initialDelaySeconds: 10
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          # ready = it has a live session with the learner (no Service routes to workers; this only shows
          # in `kubectl get pods` and in rollouts)
          readinessProbe:
            httpGet: {path: /readyz, port: metrics}
            periodSeconds: 10
            timeoutSeconds: 5
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {cpu: "1", memory: 2Gi}
          securityContext: *container-security
          volumeMounts:
            - {name: keys, mountPath: /keys, readOnly: true}
            - {name: numba-cache, mountPath: /cache/numba}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: keys
          secret:
            secretName: coma-worker-keys
            defaultMode: 288  # 0440: owner root, group fsGroup 10001
        - name: numba-cache
          emptyDir: {sizeLimit: 512Mi}
        - name: tmp
          emptyDir: {sizeLimit: 256Mi}
