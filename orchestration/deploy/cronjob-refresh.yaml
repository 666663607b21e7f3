# Kubernetes CronJob that creates a KubeRay RayJob running `ugg-pipeline refresh` every night at 02:00.
# The RayJob brings up a cluster, runs the refresh as its entrypoint and is torn down after.
# Needs: the KubeRay operator (ray.io/v1 CRDs), a service account allowed to create RayJobs
# (Role below), an image with ugg-pipeline installed, and ROOT on storage every pod reaches.
# concurrencyPolicy Forbid keeps a second job from starting while one runs; the root lease
# (ROOT/_refresh.lease.json) is the real guard: an overlapping refresh exits 75 and changes nothing.
apiVersion: batch/v1
kind: CronJob
metadata:
  name: ugg-refresh-nightly
spec:
  schedule: "0 2 * * *"
  concurrencyPolicy: Forbid
  successfulJobsHistoryLimit: 3
  failedJobsHistoryLimit: 3
  jobTemplate:
    spec:
      backoffLimit: 0
      template:
        spec:
          serviceAccountName: ugg-refresh
          restartPolicy: Never
          containers:
            - name: create-rayjob
              image: bitnami/kubectl:1.30
              command: ["/bin/sh", "-c"]
              args:
                - |
                  sed "s/RUN_ID/$(date -u +%Y%m%d%H%M)/" /config/rayjob.yaml | kubectl create -f -
              volumeMounts:
                - {name: rayjob, mountPath: /config}
          volumes:
            - name: rayjob
              configMap: {name: ugg-refresh-rayjob}
---
apiVersion: v1
kind: ConfigMap
metadata:
  name: ugg-refresh-rayjob
data:
  rayjob.yaml: |
    apiVersion: ray.io/v1
    kind: RayJob
    metadata:
      name: ugg-refresh-RUN_ID
    spec:
      entrypoint: ugg-pipeline --quiet refresh --root s3://my-bucket/ugg --objects /meshes/incoming --candidates-per-object 32 --scales 0.06,0.08,0.1,0.12,0.15 --shards 64
      shutdownAfterJobFinishes: true
      ttlSecondsAfterFinished: 86400
      rayClusterSpec:
        headGroupSpec:
          rayStartParams: {}
          template:
            spec:
              containers:
                - name: ray-head
                  image: my-registry/ugg-pipeline:latest
                  resources: {limits: {cpu: "4", memory: 16Gi}}
                  volumeMounts:
                    - {name: meshes, mountPath: /meshes, readOnly: true}
              volumes:
                - name: meshes
                  persistentVolumeClaim: {claimName: ugg-incoming-meshes}
        workerGroupSpecs:
          - groupName: trials
            replicas: 4
            rayStartParams: {}
            template:
              spec:
                containers:
                  - name: ray-worker
                    image: my-registry/ugg-pipeline:latest
                    resources: {limits: {cpu: "16", memory: 32Gi}}
                    volumeMounts:  # the catalogue stage reads the meshes on the workers
                      - {name: meshes, mountPath: /meshes, readOnly: true}
                volumes:
                  - name: meshes
                    persistentVolumeClaim: {claimName: ugg-incoming-meshes}
---
apiVersion: v1
kind: ServiceAccount
metadata:
  name: ugg-refresh
---
apiVersion: rbac.authorization.k8s.io/v1
kind: Role
metadata:
  name: ugg-refresh-create-rayjobs
rules:
  - apiGroups: ["ray.io"]
    resources: ["rayjobs"]
    verbs: ["create", "get", "list"]
---
apiVersion: rbac.authorization.k8s.io/v1
kind: RoleBinding
metadata:
  name: ugg-refresh-create-rayjobs
subjects:
  - {kind: ServiceAccount, name: ugg-refresh}
roleRef:
  apiGroup: rbac.authorization.k8s.io
  kind: Role
  name: ugg-refresh-create-rayjobs
