#!/usr/bin/env bash
# One SLURM array task per dataset, each with a local process pool on its own node.
#
#   ls -d /survey/dives/*/ > dives.txt
#   sbatch --array=0-$(( $(wc -l < dives.txt) - 1 ))%20 slurm-job-array.sh dives.txt /survey/work
#
# Task i reconstructs line i of the list into WORK/<dataset name>/, writing its --json summary
# and its log beside it. Resubmitting the same array resumes every unfinished dataset.
#SBATCH --job-name=cmapsfm
#SBATCH --cpus-per-task=16
#SBATCH --mem=32G
#SBATCH --time=08:00:00
#SBATCH --output=cmapsfm-%A_%a.out
set -uo pipefail

list=${1:?usage: slurm-job-array.sh DATASET_LIST WORK_DIR}
work=${2:?usage: slurm-job-array.sh DATASET_LIST WORK_DIR}
index=${SLURM_ARRAY_TASK_ID:?run me with sbatch --array}
images=$(sed -n "$(( index + 1 ))p" "$list")
[ -n "$images" ] || { echo "no line $(( index + 1 )) in $list" >&2; exit 2; }
name=$(basename "$images")
mkdir -p "$work"

cmapsfm run "$images" -w "$work/$name" --jobs "${SLURM_CPUS_PER_TASK:-0}" --json -q \
    > "$work/$name.json" 2> "$work/$name.log"
rc=$?
case $rc in
  0)   echo "$name: done" ;;
  3)   echo "$name: bad input: $(tail -n 1 "$work/$name.log")" ;;
  5)   echo "$name: too few matches to reconstruct" ;;
  *)   echo "$name: failed (exit $rc), see $work/$name.log" ;;
esac
exit $rc
