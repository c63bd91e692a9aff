#!/usr/bin/env bash
# What each device run executed, by stage: bash benchmarks/gpu_session.sh STAGE...
# Logs, summaries and checkpoints go to $OUT; work dirs live in /tmp/gpu on the device machine.
# A session's calls, after the kit, each about 3-5 minutes and resuming the previous one's checkpoints:
#   VARIANTS="default paper_torque" LOCO_ENVS=2048 LOCO_MIN=3 bash benchmarks/gpu_session.sh loco pack  (repeat)
#   PICK=default bash benchmarks/gpu_session.sh pick attack_all pack
#   bash benchmarks/gpu_session.sh finetune_all pack;  bash benchmarks/gpu_session.sh bench pack
# On a fresh machine, carry earlier checkpoints in ckpt/<name>.pt (and ckpt/victim.args) to resume them.
set -uo pipefail
# The device has no package index: link kernels/ and tasks/ into warpadv/ instead of pip install -e.
ln -sfn ../kernels warpadv/kernels; ln -sfn ../tasks warpadv/tasks
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; W=/tmp/gpu; mkdir -p "$OUT" "$W/keep"
train() { timeout "$1" python3 scripts/train.py --device ${DEVICE:-cuda} "${@:2}"; }
D=${ENV_DIV:-1}  # divides every env count (a dry run on the cpu)
keep() {  # the final checkpoint and summary, to $OUT and to $W/keep for later runs on this machine
  rm -f "$W/keep/$2_summary.json"  # never ship an earlier run's summary
  ckpt=$(python3 -c "import json;print(json.load(open('$1/summary.json'))['checkpoint'])" 2>/dev/null || ls -t "$1"/model_*.pt | head -1)
  cp "$ckpt" "$W/keep/$2.pt"; cp "$1/summary.json" "$W/keep/$2_summary.json"; cp "$W/keep/$2".pt "$W/keep/$2"_summary.json "$OUT/"
  tar -C "$1" -cf "$OUT/$2_tb.tar" $(cd "$1" && ls events.out.tfevents.*) 2>/dev/null; }  # one events file per chunk
fresh() { rm -f "$1/summary.json"; echo "--log-dir $1"; }  # a killed chunk must not leave the last one's summary
resume() {  # --resume from this machine's last chunk, else from a checkpoint carried in ckpt/
  [ -f "$W/keep/$1.pt" ] || { [ -f "ckpt/$1.pt" ] && cp "ckpt/$1.pt" "$W/keep/"; }
  [ -f "$W/keep/$1.pt" ] && echo "--resume $W/keep/$1.pt"; }
victim() {  # the picked Stage I policy: this machine's, a carried one, else the shipped one
  for f in "$W/keep/locomotion.pt" ckpt/locomotion.pt assets/policies/locomotion.pt; do [ -f "$f" ] && { echo "$f"; return; }; done; }
victim_args() { cat "$W/keep/victim.args" 2>/dev/null || cat ckpt/victim.args 2>/dev/null; }  # its env flags
NO_DR="--env.randomization.friction 1 1 --env.randomization.restitution 0 0 --env.randomization.payload 0 0
  --env.randomization.force 0 --env.randomization.torque 0 --env.randomization.kp 1 1 --env.randomization.kd 1 1
  --env.randomization.push-speed 0"
FLAT="--env.terrain.proportions 1 0 0 0 0 --env.terrain.max-init-level 0 --env.no-curriculum"
# Before session 3's fix the defaults were legged_gym's: rewards 1.0 / 0.5 / air time 1.0 and Kp 20, Kd 0.5
# (the gain range below is 20 x (0.8, 1.3)), with the paper's 10 N m base torque (off by default since
# session 4). Its first run, VARIANTS "paper no_torque", used those.
LEGGED_GYM="--env.rewards.tracking-lin-vel 1.0 --env.rewards.tracking-ang-vel 0.5 --env.rewards.feet-air-time 1.0
  --env.randomization.kp 0.4 0.65 --env.randomization.kd 0.4 0.65"
declare -A LOCO_VARIANT=([default]="" [paper_torque]="--env.randomization.torque 10" [flat_no_dr]="$FLAT $NO_DR"
  [legged_gym]="$LEGGED_GYM --env.randomization.torque 10" [legged_gym_no_torque]="$LEGGED_GYM")
for stage in "$@"; do case $stage in
  smoke)
    nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee "$OUT/gpu.txt"
    train 300 --task locomotion --num-envs 512 --iterations 2 --log-dir $W/smoke > "$OUT/smoke.log" 2>&1 \
      || { echo "capture failed, retrying without graphs" >> "$OUT/smoke.log";
           train 300 --task locomotion --num-envs 512 --iterations 2 --env.no-graph-capture --log-dir $W/smoke >> "$OUT/smoke.log" 2>&1; }
    tail -5 "$OUT/smoke.log" ;;
  bench)
    timeout ${BENCH_TIMEOUT:-560} python3 scripts/bench.py --device cuda --num-envs 1024 8192 4096 --steps 100 --iterations 4 \
      --out "$OUT/bench.json" > "$OUT/bench.log" 2>&1; grep -A12 "^device:" "$OUT/bench.log" ;;
  loco)  # Stage I variants side by side (VARIANTS, names from LOCO_VARIANT); each call resumes the last
    for k in ${VARIANTS:-default}; do
      echo "${LOCO_VARIANT[$k]}" > "$W/keep/loco_$k.args"
      train ${LOCO_TIMEOUT:-300} --task locomotion --num-envs $((${LOCO_ENVS:-4096} / D)) --iterations 5000 --ppo.save-interval 25 \
        --time-limit-min ${LOCO_MIN:-2.5} ${LOCO_VARIANT[$k]} $(resume loco_$k) $(fresh $W/loco_$k) > "$OUT/loco_$k.log" 2>&1 &
    done; wait
    for k in ${VARIANTS:-default}; do keep $W/loco_$k loco_$k; done ;;
  pick)  # PICK=<variant>: the Stage I run that later stages attack and finetune
    cp "$W/keep/loco_$PICK.pt" "$W/keep/locomotion.pt"; cp "$W/keep/loco_$PICK.args" "$W/keep/victim.args" ;;
  attack_all)  # the main adversary and the force-only Table IV ablations, side by side
    v="--victim $(victim) $(victim_args)"
    declare -A A=([adversary]="--num-envs $((4096 / D))" [force_all]="--num-envs $((2048 / D)) --force-only"
                  [force_no_privileged]="--num-envs $((2048 / D)) --force-only --no-privileged"
                  [force_no_air_time]="--num-envs $((2048 / D)) --force-only --no-air-time"
                  [force_no_thigh_shank]="--num-envs $((2048 / D)) --force-only --no-thigh-shank-contact"
                  [force_no_contact_forces]="--num-envs $((2048 / D)) --force-only --no-contact-forces")
    for k in "${!A[@]}"; do train ${ATTACK_TIMEOUT:-280} --task attack --iterations 3000 --time-limit-min ${ATTACK_MIN:-3.0} \
      --ppo.save-interval 25 $v ${A[$k]} $(resume $k) $(fresh $W/att_$k) > "$OUT/att_$k.log" 2>&1 & done; wait
    for k in "${!A[@]}"; do keep $W/att_$k $k; done ;;
  finetune_all)  # Stage III: Ours, Ours with hard terminations, and Naive (5% attacked), side by side
    v="--victim $(victim) $(victim_args)"
    [ -f "$W/keep/adversary.pt" ] || cp ckpt/adversary.pt "$W/keep/"
    declare -A F=([finetune_ours]="" [finetune_hard]="--env.terminations.no-stochastic" [finetune_naive]="--naive")
    for k in "${!F[@]}"; do train ${FT_TIMEOUT:-300} --task finetune --num-envs $((4096 / D)) --iterations ${FT_ITERS:-250} \
      --time-limit-min ${FT_MIN:-3.6} --ppo.save-interval 25 $v --adversary $W/keep/adversary.pt $(resume $k) \
      $(fresh $W/$k) > "$OUT/$k.log" 2>&1 & done; wait
    for k in "${!F[@]}"; do keep $W/$k $k; done ;;
  pack)  # at most 8 files come back: logs and summaries in one tar, checkpoints in tars of at most 16 MB
    python3 - "$OUT" <<'PY'
import pathlib, sys, tarfile
out = pathlib.Path(sys.argv[1])
files = sorted(p for p in out.iterdir() if p.is_file())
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
esac; done
