# One sideslip instance with its checkpoint volume, and a Service for
# vehicles and clients (Zenoh over TCP 7447). Prometheus metrics and the
# liveness and readiness probes on HTTP 9464 (docs/DEPLOY.md).
# kubectl apply -f deploy/kubernetes/sideslip.yaml
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sideslip-state
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sideslip
  labels: { app: sideslip }
spec:
  replicas: 1            # one writer per database; partition with `intake` to scale out
  strategy: { type: Recreate }
  selector:
    matchLabels: { app: sideslip }
  template:
    metadata:
      labels: { app: sideslip }
    spec:
      terminationGracePeriodSeconds: 30   # SIGTERM: drain, checkpoint, exit 0
      containers:
        - name: sideslip
          image: sideslip:0.1.0
          # --max-vehicles sized to the memory limit below (docs/PERFORMANCE.md,
          # "Memory per vehicle"): a release `sideslip serve` with 2 workers,
          # fed 100,000 new vehicles × 40 samples of the default four-state
          # model on the per-vehicle keys, had 551 MB resident (16 MB idle;
          # 10,000 vehicles: 166 MB; 40,000: 341 MB; 3.5 KB a vehicle from
          # 40,000 on, once the bounded recovery and redb caches are full).
          # The default 100,000 leaves about 45 % of the 1 Gi limit; a vehicle
          # whose config turns on the R/Q adaptation windows costs ~2 KB more.
          args: ["--instance", "$(POD_NAME)", "--metrics-listen", "0.0.0.0:9464", "--workers", "2",
                 "--max-vehicles", "100000"]
          env:
            - name: POD_NAME
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
            - name: RUST_LOG
              value: info
          ports:
            - { name: zenoh, containerPort: 7447, protocol: TCP }
            - { name: metrics, containerPort: 9464, protocol: TCP }
          # 200 while the process runs.
          livenessProbe:
            httpGet: { path: /livez, port: metrics }
            periodSeconds: 10
            failureThreshold: 3
          # 200 once the checkpoints are read and the intake subscriber is
          # declared; 503 before and while shutting down.
          readinessProbe:
            httpGet: { path: /readyz, port: metrics }
            periodSeconds: 5
          resources:
            requests: { cpu: "1", memory: 256Mi }
            limits: { memory: 1Gi }
          volumeMounts:
            - { name: state, mountPath: /var/lib/sideslip }
      volumes:
        - name: state
          persistentVolumeClaim: { claimName: sideslip-state }
---
apiVersion: v1
kind: Service
metadata:
  name: sideslip
spec:
  selector: { app: sideslip }
  ports:
    - { name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP }
    - { name: metrics, port: 9464, targetPort: metrics, protocol: TCP }
