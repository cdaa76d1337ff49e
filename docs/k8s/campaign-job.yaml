# A flightloop campaign as a Kubernetes indexed Job: one pod per shard, the shard being the
# pod's completion index, every shard into its own directory of a shared volume; then
# `flightloop campaign merge --out /shared/merged /shared/shards/*` (a pod of its own, or by
# hand) writes the one report. No cluster ran this here: tests/campaign.rs parses it and runs
# the command it names for two indices on this machine (see docs/campaigns.md).
#
# The image holds the flightloop binary on PATH and this repository's configs/ under
# /opt/flightloop (the campaign file names its loop set relative to itself). Lockstep runs
# need no real-time rights.
apiVersion: batch/v1
kind: Job
metadata:
  name: flightloop-attitude-gain
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: flightloop:latest
          command: ["sh", "-c"]
          args:
            - >-
              flightloop campaign /opt/flightloop/configs/campaigns/attitude-gain.toml
              --shard "$JOB_COMPLETION_INDEX/4" --jobs 1
              --out "/shared/shards/$JOB_COMPLETION_INDEX"
          resources:
            requests:
              cpu: "1"
          volumeMounts:
            - name: shared
              mountPath: /shared
      volumes:
        - name: shared
          persistentVolumeClaim:
            claimName: flightloop-campaigns
