#!/usr/bin/env bash
# What each device call runs, by stage: bash benchmarks/gpu_session.sh STAGE...
# Logs, summaries and checkpoints go to $OUT; work dirs live in /tmp/gpu on the device machine.
# A round of calls after the kit (../shared/gpu-kit), each 3-9 minutes, each resuming the last one's checkpoints:
#   bash benchmarks/gpu_session.sh bench pack        # all three tasks' rows, and the PPO update alone
#   bash benchmarks/gpu_session.sh factors pack      # solver factors, the shipped walker walking
#   VARIANTS="tuned paper" LOCO_MIN=8 bash benchmarks/gpu_session.sh loco pack   # Stage I A/B (repeat to extend)
#   ROWS="table5:ours table4:full" PAPER_FLAGS="--victim CKPT" bash benchmarks/gpu_session.sh paper pack  # issue 14
#     (carry ckpt/paper, unpacked here from the last call's paper_state.tar.part*: `cat ... | tar -x -C ckpt`)
# On a fresh machine, carry earlier checkpoints as ckpt/<name>.pt (git-ignored) to resume them; a checkpoint
# carries the curriculum, p_max and c_max, so a resumed chunk continues where the last one stopped.
set -uo pipefail
# The device has no package index: link kernels/ and tasks/ into warpadv/ instead of pip install -e.
ln -sfn ../kernels warpadv/kernels; ln -sfn ../tasks warpadv/tasks
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; W=/tmp/gpu; mkdir -p "$OUT" "$W/keep"
D=${ENV_DIV:-1}  # divides every env count (a dry run on the cpu)
DEVICE=${DEVICE:-cuda}
train() { timeout "$1" python3 scripts/train.py --device "$DEVICE" "${@:2}"; }
newest() { ls -t "$1"/model_*.pt 2>/dev/null | head -1; }
keep() {  # the newest checkpoint and the summary of log dir $1, as $W/keep/$2.pt and in $OUT
  ckpt=$(newest "$1"); [ -n "$ckpt" ] || return 0
  cp "$ckpt" "$W/keep/$2.pt"; cp "$W/keep/$2.pt" "$OUT/"
  [ -f "$1/summary.json" ] && cp "$1/summary.json" "$OUT/$2_summary.json"
  tar -C "$1" -cf "$OUT/$2_tb.tar" $(cd "$1" && ls events.out.tfevents.* 2>/dev/null) 2>/dev/null; }
fresh() { rm -f "$1/summary.json"; echo "--log-dir $1"; }  # a killed chunk must not leave the last one's summary
resume() {  # --resume from this machine's last chunk, else from a checkpoint carried in ckpt/
  [ -f "$W/keep/$1.pt" ] || { [ -f "ckpt/$1.pt" ] && cp "ckpt/$1.pt" "$W/keep/"; }
  [ -f "$W/keep/$1.pt" ] && echo "--resume $W/keep/$1.pt"; }
declare -A REWARDS=([tuned]="--reward-weights tuned" [paper]="--reward-weights paper"
  [tuned_torque]="--reward-weights tuned --env.randomization.torque 10"
  [paper_torque]="--reward-weights paper --env.randomization.torque 10")
for stage in "$@"; do case $stage in
  smoke)
    nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
    train 300 --task locomotion --num-envs 512 --iterations 2 --log-dir $W/smoke > "$OUT/smoke.log" 2>&1
    tail -5 "$OUT/smoke.log" ;;
  bench)  # all three tasks at 4096 envs (fast and stock PPO updates), then the update alone
    timeout ${BENCH_TIMEOUT:-420} python3 scripts/bench.py --device cuda --num-envs $((4096 / D)) --steps 100 \
      --iterations 4 --out "$OUT/bench.json" > "$OUT/bench.log" 2>&1; grep -A8 "^device:" "$OUT/bench.log"
    timeout ${PPO_TIMEOUT:-120} python3 benchmarks/ppo_update_bench.py --device cuda --out "$OUT/ppo_update.json" \
      > "$OUT/ppo_update.log" 2>&1; tail -12 "$OUT/ppo_update.log" ;;
  factors)  # the solver variants of warpadv/bench.py FACTORS, with the shipped walker
    timeout ${FACTORS_TIMEOUT:-540} python3 scripts/bench.py --device cuda --num-envs $((4096 / D)) --steps 250 \
      --factors ${FACTORS:-default iterations_10 iterations_4 ls_iterations_10 iterations_10_ls_10 tolerance_1e-5 njmax_128 njmax_96_nconmax_24 elliptic impratio_1} \
      --policy ${POLICY:-assets/policies/locomotion.pt} --out "$OUT/factors.json" > "$OUT/factors.log" 2>&1
    grep -A14 "^device:" "$OUT/factors.log" ;;
  loco)  # Stage I variants side by side (VARIANTS, names from REWARDS); each call resumes the last
    for k in ${VARIANTS:-tuned paper}; do
      train ${LOCO_TIMEOUT:-590} --task locomotion --num-envs $((${LOCO_ENVS:-4096} / D)) --iterations ${LOCO_ITERS:-1500} \
        --ppo.save-interval 25 --time-limit-min ${LOCO_MIN:-8} ${REWARDS[$k]} $(resume loco_$k) $(fresh $W/loco_$k) \
        > "$OUT/loco_$k.log" 2>&1 &
    done; wait
    for k in ${VARIANTS:-tuned paper}; do keep $W/loco_$k loco_$k; tail -3 "$OUT/loco_$k.log"; done ;;
  paper)  # rows of scripts/paper.py (ROWS="table:row ..."), side by side. The campaign's root is ckpt/paper:
    # carry it in (git-ignored), and it comes back as paper_state.tar.partNN with each stage's newest checkpoint
    R=ckpt/paper; mkdir -p $R
    for r in ${ROWS:?set ROWS}; do
      timeout ${PAPER_TIMEOUT:-590} python3 scripts/paper.py ${r%%:*} ${r##*:} --root $R --device "$DEVICE" \
        --time-limit-min ${PAPER_MIN:-8} ${PAPER_FLAGS:-} > "$OUT/${r/:/_}.log" 2>&1 &
    done; wait
    for d in $(find $R -name 'model_*.pt' -printf '%h\n' | sort -u); do ls -t $d/model_*.pt | tail -n +2 | xargs -r rm; done
    tar -C ckpt -cf - paper | split -b 15M -d - "$OUT/paper_state.tar.part"
    for r in ${ROWS}; do tail -3 "$OUT/${r/:/_}.log"; done ;;
  pack)  # at most 8 files come back: logs and summaries in one tar, checkpoints in tars of at most 16 MB
    python3 - "$OUT" <<'PY'
import pathlib, sys, tarfile
out = pathlib.Path(sys.argv[1])
files = sorted(p for p in out.iterdir() if p.is_file() and p.name != "logs.tar.gz" and ".tar.part" not in p.name)
with tarfile.open(out / "logs.tar.gz", "w:gz") as t:
    for p in files:
        if p.suffix != ".pt": t.add(p, p.name); p.unlink()
groups, size = [[]], 0
for p in (p for p in files if p.suffix == ".pt"):
    if groups[-1] and size + p.stat().st_size > 16_000_000: groups.append([]); size = 0
    groups[-1].append(p); size += p.stat().st_size
for i, g in enumerate(x for x in groups if x):
    with tarfile.open(out / f"ckpt_{i}.tar", "w") as t:
        for p in g: t.add(p, p.name); p.unlink()
print(sorted(p.name for p in out.iterdir()))
PY
    ;;
  *) echo "unknown stage $stage: smoke bench factors loco paper pack"; exit 2 ;;
esac; done
