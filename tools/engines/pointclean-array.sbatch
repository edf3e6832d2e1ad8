#!/bin/bash
# A Slurm job array running every job of a pointclean plan, one task per job.
#
#   pointclean plan /shared/tiles -o /shared/plan.json --outputs /shared/cleaned
#   N=$(python3 -c 'import json; print(len(json.load(open("/shared/plan.json"))["jobs"]))')
#   sbatch --array=0-$((N - 1)) tools/engines/pointclean-array.sbatch /shared/plan.json
#
# A task that is preempted or retried (--requeue) is safe: a finished job is recognised by its record and not run
# again. Afterwards `pointclean plan --status /shared/plan.json` lists what is done, missing or stale.
#SBATCH --job-name=pointclean
#SBATCH --cpus-per-task=4
#SBATCH --mem=4G
#SBATCH --time=01:00:00
#SBATCH --requeue
#SBATCH --output=pointclean-%A_%a.log
set -euo pipefail
PLAN=${1:?usage: sbatch --array=0-N pointclean-array.sbatch PLAN.json}
# The memory limit bounds the tiles in flight; leave headroom under --mem for the binary and buffers.
exec pointclean clean --plan "$PLAN" --job-from-env \
    --threads "${SLURM_CPUS_PER_TASK:-1}" --memory-limit 3GiB --scratch "${TMPDIR:-/tmp}"
