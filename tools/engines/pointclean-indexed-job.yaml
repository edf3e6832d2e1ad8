# A Kubernetes Indexed Job running every job of a pointclean plan: pod k runs job k (JOB_COMPLETION_INDEX).
#
#   pointclean plan /data/tiles -o /data/plan.json --outputs /data/cleaned     # on the shared volume
#   set completions and parallelism below (completions = the plan's job count), then
#   kubectl apply -f tools/engines/pointclean-indexed-job.yaml
#
# A pod that fails is retried (backoffLimitPerIndex); a job already done is a no-op. `pointclean plan --status
# /data/plan.json` checks the outputs and counts afterwards.
apiVersion: batch/v1
kind: Job
metadata:
  name: pointclean
spec:
  completionMode: Indexed
  completions: 4          # the plan's number of jobs
  parallelism: 4
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: pointclean
          image: pointclean:latest          # an image with the pointclean binary on PATH
          command: ["pointclean", "clean", "--plan", "/data/plan.json", "--job-from-env",
                    "--threads", "4", "--memory-limit", "3GiB", "--scratch", "/scratch"]
          resources:
            requests: { cpu: "4", memory: 4Gi }
            limits: { memory: 4Gi }
          volumeMounts:
            - { name: data, mountPath: /data }      # inputs, plan and outputs, at the paths the plan names
            - { name: scratch, mountPath: /scratch }
      volumes:
        - name: data
          persistentVolumeClaim: { claimName: survey-data }
        - name: scratch
          emptyDir: {}
