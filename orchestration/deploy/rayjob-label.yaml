# KubeRay RayJob: one labelling round on a fresh cluster that is torn down after.
# The image must have ugg-pipeline installed (pip install torch==2.13.0 ... -e .);
# ROOT must be storage every pod reaches (here an S3 bucket via a pyarrow URI; for MinIO add
# ?endpoint_override=HOST:PORT&scheme=http). Credentials come from a Secret into every pod's
# environment, never from the URI (docs/object-store.md).
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: ugg-label-round
spec:
  entrypoint: ugg-pipeline --quiet label --root s3://my-bucket/ugg --objects builtin --shards 64 --round 1
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    headGroupSpec:
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-head
              image: my-registry/ugg-pipeline:latest
              envFrom: [{secretRef: {name: ugg-s3-credentials}}]
              resources: {limits: {cpu: "4", memory: 16Gi}}
    workerGroupSpecs:
      - groupName: trials
        replicas: 4
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: my-registry/ugg-pipeline:latest
                envFrom: [{secretRef: {name: ugg-s3-credentials}}]
                resources: {limits: {cpu: "16", memory: 32Gi}}
      - groupName: samplers
        replicas: 1
        rayStartParams: {num-gpus: "1"}
        template:
          spec:
            containers:
              - name: ray-worker
                image: my-registry/ugg-pipeline:latest
                envFrom: [{secretRef: {name: ugg-s3-credentials}}]
                resources: {limits: {cpu: "8", memory: 32Gi, nvidia.com/gpu: "1"}}
