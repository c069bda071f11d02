# Fleet re-estimation as a Kubernetes Indexed Job: N pods, pod i runs
# `sideslip batch --partition i/N` over the same inputs and writes its own
# estimate log. Vehicle v belongs to partition fnv1a64(id bytes) mod N, so
# the pods need no coordination, and the union of the N outputs is the
# output of one run over the whole fleet.
#
# The input is a bucketed layout (docs/SPEC.md §7.6): /logs/fleet-64/bucket=K/
# for K = 0 … 63, written once from the raw logs by deploy/repartition-job.yaml
# (`sideslip repartition --buckets 64`). Bucket K holds the vehicles with
# fnv1a64(id) mod 64 = K, so pod i of 8 opens only the 8 buckets with
# K mod 8 = i: an eighth of the bytes instead of all of them (its summary's
# `input:` line says how many bytes it read). Keep N a divisor of 64
# (1, 2, 4, 8, 16, 32, 64); any other N still gives the right estimates but
# reads more buckets, with a warning. Pointed at the raw logs instead, every
# pod reads everything, as before.
#
# To use: set the image, the two volumes (the logs, read-only, and a
# writable volume for the outputs; each pod spills its temporary files
# beside its output, so that volume needs about the size of the logs' share
# of one partition free), and PARTITIONS in both places below (`completions`
# and `parallelism` must equal N in the --partition argument).
#
#   kubectl apply -f deploy/repartition-job.yaml     # once, when the logs change
#   kubectl wait --for=condition=complete job/sideslip-repartition --timeout=6h
#   kubectl apply -f deploy/batch-job.yaml
#   kubectl wait --for=condition=complete job/sideslip-batch --timeout=6h
#
# A pod that fails is retried (backoffLimitPerIndex) without rerunning the
# others; its output file appears only when complete (written under a
# temporary name, then renamed).
apiVersion: batch/v1
kind: Job
metadata:
  name: sideslip-batch
  labels:
    app.kubernetes.io/name: sideslip
    app.kubernetes.io/component: batch
spec:
  completionMode: Indexed
  completions: 8          # N partitions
  parallelism: 8          # pods at once (≤ N)
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: sideslip
        app.kubernetes.io/component: batch
    spec:
      restartPolicy: Never
      containers:
        - name: batch
          image: sideslip:latest
          env:
            # Set by the Job controller in Indexed mode; declared here so
            # that $(JOB_COMPLETION_INDEX) expands in the arguments.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          args:
            - batch
            - --input
            - /logs/fleet-64
            - --output
            - /out/estimates-$(JOB_COMPLETION_INDEX)-of-8.parquet
            - --partition
            - $(JOB_COMPLETION_INDEX)/8
            - --jobs
            - "2"
            - --memory-budget
            - "1024"
            - --quiet
          resources:
            requests:
              cpu: "2"
              memory: 1536Mi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: logs
              mountPath: /logs
              readOnly: true
            - name: out
              mountPath: /out
      volumes:
        - name: logs
          persistentVolumeClaim:
            claimName: sideslip-logs
            readOnly: true
        - name: out
          persistentVolumeClaim:
            claimName: sideslip-estimates
