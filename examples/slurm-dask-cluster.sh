#!/usr/bin/env bash
# One large dataset on several nodes: a Dask scheduler and cmapsfm on the first node, one
# single-thread Dask worker process per core on every node (the first included).
#
#   sbatch --nodes=4 slurm-dask-cluster.sh /survey/wreck/images /survey/work/wreck
#
# The images and WORK must be on a filesystem all nodes share, and cmapsfm installed in the
# environment the job runs in on every node. Resubmitting resumes the run.
#SBATCH --job-name=cmapsfm-dask
#SBATCH --ntasks-per-node=1
#SBATCH --cpus-per-task=16
#SBATCH --mem=64G
#SBATCH --time=12:00:00
#SBATCH --output=cmapsfm-dask-%j.out
set -uo pipefail

images=${1:?usage: slurm-dask-cluster.sh IMAGES WORK_DIR}
work=${2:?usage: slurm-dask-cluster.sh IMAGES WORK_DIR}
mkdir -p "$work"
scheduler_file="$work/dask-scheduler-$SLURM_JOB_ID.json"

dask scheduler --scheduler-file "$scheduler_file" --no-dashboard &
scheduler=$!
for _ in $(seq 120); do [ -s "$scheduler_file" ] && break; sleep 1; done
srun --ntasks="$SLURM_JOB_NUM_NODES" --ntasks-per-node=1 \
    dask worker --scheduler-file "$scheduler_file" --nworkers "$SLURM_CPUS_PER_TASK" \
    --nthreads 1 --no-dashboard --local-directory "${TMPDIR:-/tmp}" \
    --preload cmapsfm.core.colmap &
workers=$!

cmapsfm run "$images" -w "$work" --executor dask --scheduler "$scheduler_file" --json \
    > "$work/run.json" 2> "$work/run.log"
rc=$?
kill "$workers" "$scheduler" 2>/dev/null
wait 2>/dev/null
rm -f "$scheduler_file"
echo "cmapsfm exit $rc, summary in $work/run.json, log in $work/run.log"
exit $rc
