#!/usr/bin/env bash
# The whole GPU session, stage by stage, every result under "$OUT" (one folder, files only: the device
# tool brings back at most 8 files). Run from the repository root on the GPU machine:
#
#   bash bench/gpu_run.sh smoke reflex      # call 1 (~10 min)
#   bash bench/gpu_run.sh trials            # call 2
#   bash bench/gpu_run.sh success           # call 3
#   bash bench/gpu_run.sh                   # all four stages in one go (needs ~30 min)
#
# Stages (each under `timeout`; each program rewrites its JSON as it goes, so a cut stage keeps what
# it finished):
#   setup    always first: installs the wheels in .whl/ (mujoco-core, mujoco-mjx and their pure-Python
#            needs; shared/notes/GPU.md; and shapely, which bench.success's soundness on the true
#            polygons imports: the H200 run of 2026-12-17 stopped there without it) into $SITE, and the project (non-editable) into $PKG, so that
#            `tectum.sim` is the repo's sim/ as pyproject's package-dir says. Programs run from a
#            scratch folder with PYTHONPATH=$PKG:$SITE:<repo>, so the checkout's own tectum/ (which has
#            no sim/) never shadows the installed one; bench/ and tests/ come from the checkout.
#   smoke    tests/test_gpu.py (the reflex, a small MJX batch, sharding) -> test_gpu.txt
#   reflex   bench.reflex --device gpu: batches 1 .. 1,048,576, retina sizes 50 .. 400 with GG-CNN
#            -> reflex_gpu.json (+ .png)
#   trials   bench.trials --device gpu: MJX at 1024 .. 65536 trials against native MuJoCo on all the
#            machine's cores up to $NATIVE_MAX trials -> trials_gpu.json (+ .png)
#   success  bench.success --device gpu --engine mjx, $SUCCESS_N scenes a family -> success_gpu.json
#   adapt    bench.adapt --device gpu: the retina's adaptation stage against the raw reflex, paired and
#            interleaved, batches $ADAPT_BATCHES -> adapt_gpu.json (not in the default stages)
#   fit      bench.fit cost: the fit against fit=False, paired and interleaved, batches $FIT_BATCHES
#            -> fit_cost_gpu.json (not in the default stages)
#   before   bench.fit before: this code's reflex against the code before issue 8's fit, batches
#            $BEFORE_BATCHES -> fit_before_gpu.json (not in the default stages; needs the git history)
# and log.txt (versions, the card, nvidia-smi, then everything printed). At most 8 files come back
# from a call: run the stages over two or more calls (as above), not all at once, to keep every PNG.
#
# Knobs (environment): OUT, T_SMOKE, T_REFLEX, T_TRIALS, T_SUCCESS (seconds per stage), REFLEX_BATCHES,
# REFLEX_SIZES, TRIAL_BATCHES, NATIVE_MAX, NATIVE_1THREAD_MAX, SUCCESS_N,
# SUCCESS_FAMILIES, WORKERS.
set -uo pipefail

REPO=$(cd "$(dirname "$0")/.." && pwd)
OUT=${OUT:-$REPO/out/gpu}
SITE=${SITE:-/tmp/tectum-site}
PKG=${PKG:-/tmp/tectum-pkg}
RUN=${RUN:-/tmp/tectum-run}
PY=${PY:-python3}
NPROC=$(nproc 2>/dev/null || echo 16)
WORKERS=${WORKERS:-$NPROC}
T_SMOKE=${T_SMOKE:-180}
T_REFLEX=${T_REFLEX:-360}
T_TRIALS=${T_TRIALS:-560}
T_SUCCESS=${T_SUCCESS:-560}
REFLEX_BATCHES=${REFLEX_BATCHES:-1,16,256,4096,16384,65536,262144,1048576}
REFLEX_SIZES=${REFLEX_SIZES:-50,100,200,300,400}
TRIAL_BATCHES=${TRIAL_BATCHES:-1024 4096 16384 32768}
NATIVE_MAX=${NATIVE_MAX:-16384}
NATIVE_1THREAD_MAX=${NATIVE_1THREAD_MAX:-1024}
SUCCESS_N=${SUCCESS_N:-2048}
SUCCESS_FAMILIES=${SUCCESS_FAMILIES:-}
ADAPT_BATCHES=${ADAPT_BATCHES:-1,256,4096,65536}
T_ADAPT=${T_ADAPT:-300}
FIT_BATCHES=${FIT_BATCHES:-1024,16384,65536}
T_FIT=${T_FIT:-300}
BEFORE_BATCHES=${BEFORE_BATCHES:-4096,16384,65536}
T_BEFORE=${T_BEFORE:-240}
STAGES=${*:-smoke reflex trials success}

mkdir -p "$OUT" "$RUN"
LOG="$OUT/log.txt"
export PYTHONUNBUFFERED=1 PYTHONDONTWRITEBYTECODE=1
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # JAX takes memory as it needs it: peaks are the program's
export JAX_COMPILATION_CACHE_DIR=$RUN/jax-cache
say() { echo "[gpu_run $(date +%H:%M:%S)] $*" | tee -a "$LOG"; }

setup() {
  say "setup: wheels from $REPO/.whl into $SITE"
  ls "$REPO"/.whl/*.whl >/dev/null 2>&1 || { say "no wheels in $REPO/.whl (carry .whl)"; return 1; }
  "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" \
    "$REPO"/.whl/*.whl >>"$LOG" 2>&1 || { say "wheel install failed"; return 1; }
  rm -rf "$PKG"
  # the project, non-editable (tectum and tectum.sim <- sim/); a plain copy of the same layout where
  # pip cannot build it (no setuptools)
  if ! (cd "$RUN" && "$PY" -m pip install -q --no-index --no-deps --no-build-isolation --no-compile \
        --target "$PKG" "$REPO") >>"$LOG" 2>&1; then
    say "pip could not build the project: copying tectum/ and sim/ into $PKG/tectum"
    rm -rf "$PKG" && mkdir -p "$PKG/tectum/sim" && cp "$REPO"/tectum/*.py "$PKG/tectum/" && cp "$REPO"/sim/*.py "$PKG/tectum/sim/"
  fi
  export PYTHONPATH="$PKG:$SITE:$REPO${PYTHONPATH:+:$PYTHONPATH}"
  cd "$RUN" || return 1
  "$PY" - >>"$LOG" 2>&1 <<'EOF' || { say "import check failed (see log.txt)"; return 1; }
import os, tectum, tectum.sim.trials, bench, mujoco
from mujoco import mjx
assert tectum.__file__.startswith(os.environ["PKG"]), tectum.__file__
assert tectum.sim.__file__.startswith(os.environ["PKG"]), tectum.sim.__file__
print("imports ok:", tectum.__file__, tectum.sim.__file__, bench.__file__, "mujoco", mujoco.__version__)
EOF
  { echo "date: $(date -u)"; echo "repo: $REPO"; (cd "$REPO" && git rev-parse HEAD 2>/dev/null) || echo "git: n/a";
    nvidia-smi 2>&1 | head -20; nproc; free -g;
    "$PY" -c "import sys, jax, jaxlib, numpy, mujoco; print(sys.version); print('jax', jax.__version__, 'jaxlib', jaxlib.__version__, 'numpy', numpy.__version__, 'mujoco', mujoco.__version__); print(jax.devices())";
  } >>"$LOG" 2>&1
  say "setup done: $(tail -1 "$LOG")"
}

stage() {  # stage NAME SECONDS command...
  local name=$1 secs=$2; shift 2
  say "stage $name (timeout ${secs}s): $*"
  local t0=$SECONDS
  timeout --signal=TERM --kill-after=15 "$secs" "$@" 2>&1 | tee -a "$LOG" | tail -40
  local rc=${PIPESTATUS[0]}
  say "stage $name: exit $rc after $((SECONDS - t0))s$([ "$rc" = 124 ] && echo ' (timed out: its JSON holds what finished)')"
  return 0
}

export PKG
setup || { say "setup failed: nothing run"; exit 1; }
for s in $STAGES; do
  case $s in
    smoke)   stage smoke "$T_SMOKE" bash -c "$PY -m pytest -q -rs -p no:cacheprovider '$REPO/tests/test_gpu.py' > '$OUT/test_gpu.txt' 2>&1; rc=\$?; tail -15 '$OUT/test_gpu.txt'; exit \$rc" ;;
    reflex)  stage reflex "$T_REFLEX" "$PY" -m bench.reflex --device gpu --batch-sizes "$REFLEX_BATCHES" \
               --sizes "$REFLEX_SIZES" --json "$OUT/reflex_gpu.json" ;;
    trials)  stage trials "$T_TRIALS" "$PY" -m bench.trials --device gpu --batch-sizes $TRIAL_BATCHES \
               --native-max "$NATIVE_MAX" --native-1thread-max "$NATIVE_1THREAD_MAX" \
               --threads "$NPROC" --workers "$WORKERS" --json "$OUT/trials_gpu.json" ;;
    success) stage success "$T_SUCCESS" "$PY" -m bench.success --device gpu --engine mjx --n "$SUCCESS_N" \
               --workers "$WORKERS" ${SUCCESS_FAMILIES:+--families $SUCCESS_FAMILIES} --json "$OUT/success_gpu.json" ;;
    adapt)   stage adapt "$T_ADAPT" "$PY" -m bench.adapt --device gpu --batch-sizes "$ADAPT_BATCHES" --repeats 15 \
               --json "$OUT/adapt_gpu.json" ;;
    fit)     stage fit "$T_FIT" "$PY" -m bench.fit cost --batches "$FIT_BATCHES" --repeats 5 \
               --json "$OUT/fit_cost_gpu.json" ;;
    before)  stage before "$T_BEFORE" "$PY" -m bench.fit before --batches "$BEFORE_BATCHES" --repeats 5 \
               --json "$OUT/fit_before_gpu.json" ;;
    *) say "unknown stage $s (smoke, reflex, trials, success, adapt, fit, before)" ;;
  esac
done
say "done: $(ls "$OUT" | tr '\n' ' ')"
