# A quadstack campaign as a Kubernetes indexed Job: pod k (JOB_COMPLETION_INDEX, 0-based) flies
# shard k+1 of SHARDS and writes it to the results volume, whole or not at all; a second Job
# waits for every shard there and merges them into sweep.json and results/. A pod that fails
# is retried (backoffLimitPerIndex) and a finished shard is never flown again.
#
#   kubectl create configmap quadstack-campaign --from-file=campaign.toml=configs/campaigns/envelope.toml
#   kubectl apply -f deploy/k8s/sweep-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/quadstack-sweep-merge
#
# Kubernetes 1.33 or later (backoffLimitPerIndex and maxFailedIndexes are stable there; on
# 1.29-1.32 they are beta, on by default). The image: one with a POSIX sh and sleep (not a
# distroless or scratch image) and the quadstack binary at /usr/local/bin/quadstack, built
# from this repository with `cargo build --release`; pin its tag. SHARDS must equal the Job's completions (16
# here): change both together. The volume must be writable from every node that runs a pod
# (ReadWriteMany: NFS, CephFS, a cloud file store).
#
# Resources are set from the measured cost (docs/research/campaigns.md, "Past one machine"):
# one core per pod (the shard runs one thread per requested core, RAYON_NUM_THREADS), and
# memory flat in the number of flights (streaming histograms).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: quadstack-sweep-results
spec:
  accessModes: ["ReadWriteMany"]
  resources:
    requests:
      storage: 1Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: quadstack-sweep
  labels:
    app.kubernetes.io/name: quadstack-sweep
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: quadstack-sweep
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: quadstack:latest
          env:
            - name: SHARDS
              value: "16"
            - name: CAMPAIGN
              value: /cfg/campaign.toml
            - name: OUT
              value: /out
            - name: QUADSTACK
              value: /usr/local/bin/quadstack
            - name: RAYON_NUM_THREADS
              value: "1"
          command:
            - sh
            - -c
            - |
              set -eu
              i=$((JOB_COMPLETION_INDEX + 1))
              shard="$OUT/shard-$i-of-$SHARDS.json"
              if [ -s "$shard" ]; then echo "shard $i/$SHARDS: already done"; exit 0; fi
              exec "$QUADSTACK" sweep --campaign "$CAMPAIGN" --shard "$i/$SHARDS" --shard-out "$shard"
          resources:
            requests:
              cpu: "1"
              memory: 64Mi
            limits:
              cpu: "1"
              memory: 256Mi
          volumeMounts:
            - name: campaign
              mountPath: /cfg
              readOnly: true
            - name: results
              mountPath: /out
      volumes:
        - name: campaign
          configMap:
            name: quadstack-campaign
        - name: results
          persistentVolumeClaim:
            claimName: quadstack-sweep-results
---
apiVersion: batch/v1
kind: Job
metadata:
  name: quadstack-sweep-merge
  labels:
    app.kubernetes.io/name: quadstack-sweep-merge
spec:
  backoffLimit: 2
  # From `kubectl apply`, the shards' wall time at most, then the merge gives up (a shard
  # that never came, an index that failed for good): raise it for a longer campaign.
  activeDeadlineSeconds: 86400
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: quadstack:latest
          env:
            - name: SHARDS
              value: "16"
            - name: CAMPAIGN
              value: /cfg/campaign.toml
            - name: OUT
              value: /out
            - name: QUADSTACK
              value: /usr/local/bin/quadstack
            - name: POLL_S
              value: "10"
          command:
            - sh
            - -c
            - |
              set -eu
              files=""
              i=1
              while [ "$i" -le "$SHARDS" ]; do
                f="$OUT/shard-$i-of-$SHARDS.json"
                until [ -s "$f" ]; do sleep "$POLL_S"; done
                files="$files $f"
                i=$((i + 1))
              done
              exec "$QUADSTACK" sweep merge --campaign "$CAMPAIGN" --json "$OUT/sweep.json" --out "$OUT/results" $files
          # It sleeps until the shards are there: a sliver of a core until then.
          resources:
            requests:
              cpu: 10m
              memory: 64Mi
            limits:
              cpu: "1"
              memory: 512Mi
          volumeMounts:
            - name: campaign
              mountPath: /cfg
              readOnly: true
            - name: results
              mountPath: /out
      volumes:
        - name: campaign
          configMap:
            name: quadstack-campaign
        - name: results
          persistentVolumeClaim:
            claimName: quadstack-sweep-results
