#!/usr/bin/env bash
# Clean-venv install time of a commit, as .ci/run installs it.
#   usage: benchmarks/bench_install.sh WORKDIR COMMIT [REPO]
# Clones REPO (default: this checkout) at COMMIT into WORKDIR/src, makes WORKDIR/venv, and writes
# WORKDIR/times.txt: seconds of `pip install torch==2.13.0` and of `pip install -c constraints.txt -e .`,
# and counts of warning and backtracking lines in pip's output (full output in WORKDIR/*.log).
set -u
workdir=$1; commit=$2; repo=${3:-$(cd "$(dirname "$0")/.." && pwd)}
rm -rf "$workdir"; mkdir -p "$workdir"
git clone -q "$repo" "$workdir/src" && git -C "$workdir/src" checkout -q "$commit"
cd "$workdir"
python3 -m venv venv
. venv/bin/activate
python -m pip install -q --upgrade pip > pip-upgrade.log 2>&1
s=$(date +%s.%N); pip install torch==2.13.0 > torch.log 2>&1; e=$(date +%s.%N)
echo "torch_s $(echo "$e - $s" | bc)" > times.txt
s=$(date +%s.%N); pip install -c src/constraints.txt -e src > pkg.log 2>&1; rc=$?; e=$(date +%s.%N)
echo "pkg_s $(echo "$e - $s" | bc) rc $rc" >> times.txt
echo "pkg_log_lines $(wc -l < pkg.log) warning_lines $(grep -ci warning pkg.log)" \
     "backtrack_lines $(grep -ci -E 'taking longer|backtrack' pkg.log) opentelemetry_lines $(grep -ci opentelemetry pkg.log)" >> times.txt
