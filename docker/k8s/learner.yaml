# The learner: one replica, its run directory on a PersistentVolumeClaim (/runs), `--resume auto`, CURVE on.
# A killed or evicted learner comes back on the same claim and continues from its last checkpoint. Note that
# a run that finishes exits 0 and a StatefulSet restarts it anyway (restartPolicy Always): the restarted
# learner finds the finished run and exits again; scale it to 0 when a run is done.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: coma-learner
  namespace: coma
  labels:
    app.kubernetes.io/name: coma-dist
    app.kubernetes.io/component: learner
    app.kubernetes.io/part-of: coma-dist
spec:
  replicas: 1
  serviceName: coma-learner
  selector:
    matchLabels:
      app.kubernetes.io/name: coma-dist
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: coma-dist
        app.kubernetes.io/component: learner
        app.kubernetes.io/part-of: coma-dist
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9100"
        prometheus.io/path: /metrics
    spec:
      serviceAccountName: coma
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 90  # SIGTERM: checkpoint, goodbye to the workers, exit 0
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      initContainers:
        # The root filesystem is read-only, but numba must be able to write its cache: start from the
        # kernels the image compiled, in a writable emptyDir.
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
        - name: learner
          image: coma-dist:0.1.0
          imagePullPolicy: Always
          # --threads matches the CPU limit below
          command:
            - coma-learner
            - configs/3m.yaml
            - --bind
            - 0.0.0.0
            - --server-key
            - /keys/server.key_secret
            - --allowed
            - /keys/allowed.keys
            - --resume
            - auto
            - --threads
            - "2"
            - --metrics-port
            - "9100"
            - --metrics-bind
            - 0.0.0.0
            - --run-dir
            - /runs/3m
          env:
            - {name: NUMBA_CACHE_DIR, value: /cache/numba}
            - {name: MPLCONFIGDIR, value: /tmp/matplotlib}
            - {name: HOME, value: /tmp}
          ports:
            - {name: episodes, containerPort: 5555}
            - {name: params, containerPort: 5556}
            - {name: control, containerPort: 5557}
            - {name: metrics, containerPort: 9100}
          startupProbe:  # resuming a checkpoint may take a while; liveness starts after this passes
            httpGet: {path: /healthz, port: metrics}
            periodSeconds: 10
            failureThreshold: 30
          livenessProbe:
            httpGet: {path: /healthz, port: metrics}
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          readinessProbe:
            httpGet: {path: /readyz, port: metrics}
            periodSeconds: 10
            timeoutSeconds: 5
          resources:
            requests: {cpu: "2", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          securityContext: *container-security
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: keys, mountPath: /keys, readOnly: true}
            - {name: numba-cache, mountPath: /cache/numba}
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: keys
          secret:
            secretName: coma-learner-keys
            defaultMode: 288  # 0440: owner root, group fsGroup 10001
        - name: numba-cache
          emptyDir: {sizeLimit: 512Mi}
        - name: tmp
          emptyDir: {sizeLimit: 1Gi}
  volumeClaimTemplates:
    - metadata:
        name: runs
        labels:
          app.kubernetes.io/name: coma-dist
          app.kubernetes.io/component: learner
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
