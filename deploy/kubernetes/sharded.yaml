# A fleet split over several sideslip instances by shard (docs/PROTOCOL.md
# §15, docs/DEPLOY.md "A fleet over several instances"): a Zenoh router that
# gateways and backends connect to, and a StatefulSet whose pod ordinal picks
# the instance's block of shards (`--shards ORDINAL/REPLICAS`). Kubernetes
# gives each instance its identity and its own checkpoint volume, so an
# instance that restarts resumes its shards from its checkpoint while the
# others keep serving; no consensus of our own.
#
# Keep `replicas` and the N of `--shards $(POD_INDEX)/N` equal, and the shard
# count the same everywhere (the gateways' included). POD_INDEX comes from the
# label `apps.kubernetes.io/pod-index` (Kubernetes 1.28 or later).
# kubectl apply -f deploy/kubernetes/sharded.yaml
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sideslip-router
  labels: { app: sideslip-router }
spec:
  replicas: 1
  selector:
    matchLabels: { app: sideslip-router }
  template:
    metadata:
      labels: { app: sideslip-router }
    spec:
      containers:
        - name: router
          image: sideslip:0.1.0
          command: ["/usr/local/bin/sideslip", "router", "--listen", "tcp/0.0.0.0:7447"]
          ports:
            - { name: zenoh, containerPort: 7447, protocol: TCP }
          resources:
            requests: { cpu: "1", memory: 128Mi }
            limits: { memory: 512Mi }
---
apiVersion: v1
kind: Service
metadata:
  name: sideslip-router
spec:
  selector: { app: sideslip-router }
  ports:
    - { name: zenoh, port: 7447, targetPort: zenoh, protocol: TCP }
---
apiVersion: v1
kind: Service
metadata:
  name: sideslip-shards      # headless: the StatefulSet's pod identities
spec:
  clusterIP: None
  selector: { app: sideslip-shards }
  ports:
    - { name: metrics, port: 9464, targetPort: metrics, protocol: TCP }
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: sideslip-shards
  labels: { app: sideslip-shards }
spec:
  serviceName: sideslip-shards
  replicas: 4                 # = N in --shards below
  podManagementPolicy: Parallel
  selector:
    matchLabels: { app: sideslip-shards }
  template:
    metadata:
      labels: { app: sideslip-shards }
    spec:
      terminationGracePeriodSeconds: 30   # SIGTERM: drain, checkpoint, exit 0
      containers:
        - name: sideslip
          image: sideslip:0.1.0
          command:
            - /usr/local/bin/sideslip
            - serve
            - --config
            - /etc/sideslip/sideslip.toml
            - --mode
            - client
            - --connect
            - tcp/sideslip-router:7447
            - --db
            - /var/lib/sideslip/sideslip-state.redb
            - --instance
            - $(POD_NAME)
            - --shards
            - $(POD_INDEX)/4
            - --metrics-listen
            - 0.0.0.0:9464
          env:
            - name: POD_NAME
              valueFrom: { fieldRef: { fieldPath: metadata.name } }
            - name: POD_INDEX
              valueFrom: { fieldRef: { fieldPath: "metadata.labels['apps.kubernetes.io/pod-index']" } }
            - name: RUST_LOG
              value: info
          ports:
            - { name: metrics, containerPort: 9464, protocol: TCP }
          livenessProbe:
            httpGet: { path: /livez, port: metrics }
            periodSeconds: 10
            failureThreshold: 3
          readinessProbe:
            httpGet: { path: /readyz, port: metrics }
            periodSeconds: 5
          resources:
            requests: { cpu: "1", memory: 256Mi }
            limits: { memory: 1Gi }
          volumeMounts:
            - { name: state, mountPath: /var/lib/sideslip }
  volumeClaimTemplates:
    - metadata:
        name: state
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 1Gi
