# The raw sample logs rewritten once as a bucketed layout (docs/SPEC.md §7.6)
# for deploy/batch-job.yaml: `sideslip repartition` reads every log under
# /logs/raw and writes /logs/fleet-64/bucket=K/part-00000.parquet, K = 0 … 63,
# bucket K holding the vehicles with fnv1a64(id bytes) mod 64 = K. The layout
# appears only when complete (written under a temporary name, then renamed);
# an existing /logs/fleet-64 is never overwritten: remove it to rebuild.
#
# One pod, one pass over the logs; memory: the 64 writers' buffered row
# groups (--memory-budget) plus about 100 MB.
#
#   kubectl apply -f deploy/repartition-job.yaml
#   kubectl wait --for=condition=complete job/sideslip-repartition --timeout=6h
apiVersion: batch/v1
kind: Job
metadata:
  name: sideslip-repartition
  labels:
    app.kubernetes.io/name: sideslip
    app.kubernetes.io/component: repartition
spec:
  backoffLimit: 2
  template:
    metadata:
      labels:
        app.kubernetes.io/name: sideslip
        app.kubernetes.io/component: repartition
    spec:
      restartPolicy: Never
      containers:
        - name: repartition
          image: sideslip:latest
          args:
            - repartition
            - --input
            - /logs/raw
            - --output
            - /logs/fleet-64
            - --buckets
            - "64"
            - --memory-budget
            - "1024"
          resources:
            requests:
              cpu: "1"
              memory: 1536Mi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: logs
              mountPath: /logs
      volumes:
        - name: logs
          persistentVolumeClaim:
            claimName: sideslip-logs
