#!/usr/bin/env bash
# What each GPU call runs, by stage: bash benchmarks/gpu_session.sh STAGE...   (the campaign: results/campaign/README.md)
# Everything returned goes to $OUT (at most 8 files of 16 MB); work dirs live in /tmp/gpu on the device machine.
# A fresh machine's calls, back to back (it goes back after 30 s idle), the kit from ../shared/gpu-kit/make-kit.sh
# with KIT_PART = 63 MiB less the tree a call carries (`parking.CALL_CARRY_MIB`; park prints both), since one call
# carries at most 64 MiB and the committed campaign checkpoints grow the tree (`du -cm` rounds each file up: too high);
# `python scripts/paper.py park --root ROOT --keep $ROWS` (then commit) takes the finished checkpoints those rows do
# not train on out of the tree, and prints the tree and the kit part that fits beside it:
#   1. carry .devkit/kit.tar.part00 and .devkit/ppo_whl: move the part to /tmp/kit, pip install ppo_whl into
#      /tmp/ppo_site, run benchmarks/ppo_update_bench.py (needs no kit: a GPU number even if the machine goes);
#      ppo_whl is rsl-rl-lib's wheels out of the kit (1.3 MB): mkdir -p .devkit/ppo_whl && cat .devkit/kit.tar.part*
#      | tar -x -C .devkit/ppo_whl --wildcards './rsl_rl_lib-*' './tensordict-*' './pyvers-*' './cloudpickle-*'
#      './git*' './smmap-*'
#   2.. the next parts;  the last part + install-kit.sh (+ .warpcache.tgz), then `checks cache pack` on a GPU kind
#      not benched yet (else `cudatest paper cache pack`);  `sbs pack` where side by side is still open;
#   Where `paper.py park --carry` took the runs in progress out of the tree too, the kit calls carry the smaller tree
#      and the first training call carries ROOT/.parked as well (a warm machine keeps it), or, where the two pass a
#      call, the copies that park prints for each call: each row writes its checkpoints back from there before it
#      trains.
#   7 and on. `paper pack` (a machine's first one stops at FIRST_PAPER_S=270 s, since a machine taken back mid-call
#      returns nothing); each call resumes the last one's chunks. Between calls, `python scripts/paper.py unpack
#      FILES_DIR` in the repo root takes what came back (the stage folders that trained further, the console logs,
#      the kernel cache), then commit, while the next call runs if need be; a call made before the unpack catches
#      up on what the machine returned last ($W/returned below). Where the checkpoints unpacked leave no room
#      for the next call's copies, `paper.py park --carry` again and commit: that call takes them back from
#      $W/returned (on 2026-12-25 two returned 2,725 checkpoints grew the tree from 22 to 39 MiB). Later calls on a
#      warm machine need no install-kit.sh: this script sets PYTHONPATH itself.
# Every stage fits the call's deadline (DEADLINE_S, default 560 s of the 600 a call may run), and `pack` runs on
# exit, so a call cut short by its own timeouts still returns what it has. Logs gather in /tmp/gpu/logs.
#   cudatest the CUDA PPO test alone: the graph's capture, and its replay under torch's sync checking (feedforward
#            and GRU)
#   grubench ppo_update_bench.py's GRU adversary at 4096 envs (rsl-rl's recurrent update and FastPPO's CUDA graph,
#            each with and without TF32; FastPPO's eager recurrent update is rsl-rl's on cuda, FINDINGS 60):
#            collection and update seconds an iteration, into ppo_update_gru.json
#   checks   the GPU checks, once per GPU kind: cudatest, then bench.py's three tasks (fast and stock update) at
#            4096 envs
#   sbs      2 and 4 Stage I processes side by side at 4096 envs, and one at 8192: aggregate env-steps/s (all
#            their env steps over the span from the first start to the last end of training, so a process that
#            trains alone for a while lowers it) against bench's single process; writes the Stage I rows worth
#            running side by side to /tmp/gpu/stage1_rows
#   paper    rows of scripts/paper.py (ROWS="table5:baseline:1 table4:full:2@1", table:row:seed[:root][@pass], @2: the
#            row's pass 2, `paper.py --pass`, so that one call mixes passes; default:
#            sbs's choice, else table5:baseline:1), ROWS_AT_ONCE (default 2) side by side and the next as one ends,
#            each for PAPER_MIN minutes (at most what the deadline leaves), in the committed campaign root
#            results/campaign or the one a row names; PAPER_FLAGS go to every row; on cuda the GPU's load and memory
#            every 15 s into gpu_load.txt
#   factors  the solver variants of warpadv/evaluation/bench.py FACTORS, with the shipped walker
#   eval     evaluate.py report at the paper's 240 agents on the GPU, sim-to-sim left to the CPU (--budget.sim2sim-trials
#            0): EVAL_POLICIES="name ckpt ..." (default: each campaign root's newest Stage I checkpoint of seed 1 and the
#            shipped walker; EVAL_SET=table5: ROOT's Table V rows trained so far, finished or not, those of pass EVAL_PASS
#            where set, against ROOT's Ours adversary, or nothing where it is untrained, parked or short of the pass)
#            against ADVERSARY (default: the shipped one; it overrides Ours'), EVAL_FLAGS to the report; returns
#            report.tgz (`paper.py evaluate`: the cpu's, resumable)
#   cache    Warp's kernel cache into $OUT, and how many of its CUDA modules this machine compiled (those with a .cu
#            source newer than the carried cache's unpacking); `paper.py unpack` joins it into .warpcache.tgz.
#            .warpcache.tgz (git-ignored) travels with the last kit part, so a fresh machine skips the compile; without
#            a machine's, `python scripts/paper.py kernel-cache` compiles one on the CPU (3 MB)
#   pack     (on exit) logs into one tar; the campaign's stage folders changed in this call, tidied (curves.csv,
#            the newest checkpoint), without event files, and each paper row's console log as
#            ROOT/console/<UTC start>_<table>_<row>_<seed>.log.gz, into parts of 15 MB
set -uo pipefail
# Bad knobs stop here, in one line, before the kit or a compile is spent on them.
bad() { echo "gpu_session.sh: $1" >&2; exit 2; }
for knob in FIRST_PAPER_S SBS_ITERS ENV_DIV ROWS_AT_ONCE ROW_MARGIN_S; do
  v=${!knob:-}; [ -z "$v" ] || [[ $v =~ ^[1-9][0-9]*$ ]] || bad "$knob=$v is not a whole number above 0: set it to seconds (or a count), or unset it"
done
[ -z "${DEADLINE_S:-}" ] || { [[ $DEADLINE_S =~ ^[1-9][0-9]*$ ]] && (( DEADLINE_S >= 120 )); } \
  || bad "DEADLINE_S=$DEADLINE_S is not a whole number of seconds from 120 on (each stage keeps a margin of up to 60 s): set it like DEADLINE_S=560, or unset it"
[ -z "${PAPER_MIN:-}" ] || [[ $PAPER_MIN =~ ^[0-9]*\.?[0-9]+$ && $PAPER_MIN =~ [1-9] ]] || bad "PAPER_MIN=$PAPER_MIN is not a number of minutes above 0: set it like PAPER_MIN=8, or unset it for the call's deadline"
for r in ${ROWS:-}; do
  [[ $r =~ ^(table[45]|memory|share):[a-z0-9_]+:[1-9][0-9]*(:results/campaign[A-Za-z0-9_-]*)?(@[1-9][0-9]*)?$ ]] \
    || bad "ROWS entry '$r' is not table:row:seed[:root][@pass]: write it like table5:baseline:1, table4:full:2:results/campaign-tuned@1 or table4:full:1@2"
  if [[ " ${PAPER_FLAGS:-} " =~ " --iterations"[=\ ] ]]; then
    [[ $r != *@* ]] || bad "ROWS entry '$r' names a pass and PAPER_FLAGS an --iterations, which paper.py refuses beside a pass: drop one"
  else  # the tasks' default lengths would become the run's target, past the pass it is in (Stage I has one length)
    [[ $r == *@* || $r == table5:baseline:* ]] || bad "ROWS entry '$r' names no pass and PAPER_FLAGS no --iterations: write it $r@1 or $r@2, or give PAPER_FLAGS an --iterations"
  fi
done
[ -z "${EVAL_PASS:-}" ] || [[ $EVAL_PASS =~ ^[1-9][0-9]*$ ]] || bad "EVAL_PASS=$EVAL_PASS is no pass number: set it like EVAL_PASS=2, or unset it for pass 1's folders"
case ${EVAL_SET:-stage1} in stage1|table5) ;; *) bad "EVAL_SET=$EVAL_SET is neither stage1 nor table5: set one, or unset it for stage1" ;; esac
for stage in "$@"; do case $stage in cudatest|grubench|checks|sbs|paper|factors|eval|cache|pack) ;;
  *) bad "unknown stage '$stage': choose from cudatest grubench checks sbs paper factors eval cache pack, one word each" ;;
esac; done
read -rd '' -a eval_policies <<< "${EVAL_POLICIES:-}"  # every line's words, and no glob expanded
if [[ " $* " == *" eval "* ]]; then
  (( ${#eval_policies[@]} % 2 == 0 )) || bad "EVAL_POLICIES has ${#eval_policies[@]} word(s): give name and checkpoint pairs, like EVAL_POLICIES=\"paper results/campaign/stage1/seed1/model_1999.pt\""
  for ((i = 1; i < ${#eval_policies[@]}; i += 2)); do
    [ -f "${eval_policies[i]}" ] || bad "EVAL_POLICIES: ${eval_policies[i]} is no file: give a checkpoint of this tree"
  done
  [ -f "${ADVERSARY:-assets/policies/adversary.pt}" ] || bad "ADVERSARY=${ADVERSARY:-assets/policies/adversary.pt} is no file: give an adversary checkpoint, or unset it for the shipped one"
fi
# The device has no package index: link kernels/ and tasks/ into warpadv/ instead of pip install -e.
ln -sfn ../kernels warpadv/kernels; ln -sfn ../tasks warpadv/tasks
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; W=/tmp/gpu; mkdir -p "$OUT" "$W"
ROOT=${ROOT:-results/campaign}; DEVICE=${DEVICE:-cuda}  # DEVICE=cpu: a dry run here
# the carried cache's files keep their archive times, so what this machine compiles is newer than the marker
if [ -f .warpcache.tgz ] && [ ! -d ~/.cache/warp ]; then mkdir -p ~/.cache && tar -xzf .warpcache.tgz -C ~/.cache && touch "$W/cache_carried"; fi
L=$W/logs; rm -rf "$L" "$W/console_logs"; mkdir -p "$L"; touch "$W/start"  # this call's logs; pack returns what changed after it
# This tree is a copy of the caller's: what this machine returned before and the caller has not unpacked yet (it
# called again first) comes back from $W/returned, or those chunks would train again (CATCH_UP=0: train on the tree);
# so does a returned checkpoint the caller unpacked and parked since, which the call then need not carry
if [ -d "$W/returned" ] && [ "${CATCH_UP:-1}" != 0 ]; then
  python3 -c "import sys; from warpadv.campaign.returns import catch_up; [print(x) for x in catch_up(sys.argv[1], parked_too=True)]" \
    "$W/returned" | tee "$L/catch_up.txt"
fi
END=$((SECONDS + ${DEADLINE_S:-560}))
left() { local s=$(( END - SECONDS - ${1:-0} )); echo $(( s > 1 ? s : 1 )); }  # to the deadline, less a margin (timeout 0 is none)
pack() {
  for root in results/campaign*; do python3 scripts/paper.py tidy --root "$root" > /dev/null 2>&1; done
  # each paper row's console log, compressed, into its root: committed with the checkpoints it made
  if [ -f "$W/console_logs" ]; then
    while read -r log dest; do [ -f "$log" ] && mkdir -p "$(dirname "$dest")" && gzip -9c "$log" > "$dest"; done < "$W/console_logs"
    rm -f "$W/console_logs"
  fi
  cp "$L"/* "$OUT"/ 2>/dev/null
  (cd "$OUT" && find . -maxdepth 1 -type f \( -name '*.log' -o -name '*.json' -o -name '*.jsonl' -o -name '*.txt' \) \
    -printf '%P\0' | tar -czf logs.tgz --null -T - --remove-files)
  changed=$(find results/campaign* -newer "$W/start" -type f ! -name 'events.out.tfevents.*' ! -name .lock ! -name '*.partial' \
    ! -name '*.tmp' ! -path '*/git/*' 2>/dev/null)
  if [ -n "$changed" ]; then
    tar -cf - $changed | split -b 15M -d - "$OUT/campaign.tar.part"
    # what the next call catches up on: each stage folder returned replaces the one kept, no stale file stays
    for d in $(for f in $changed; do dirname "$f"; done | sort -u); do [ -f "$d/progress.json" ] && rm -rf "$W/returned/$d"; done
    mkdir -p "$W/returned" && tar -cf - $changed | tar -x -C "$W/returned"
  fi
  ls -la "$OUT"
}
[[ " $* " == *" pack "* ]] && trap pack EXIT
sbs() {  # N processes of Stage I at E envs side by side for K iterations: their aggregate (ledger.side_by_side)
  local n=$1 e=$2 k=$3 i
  for i in $(seq "$n"); do
    timeout "$(left 60)" python3 scripts/train.py --task locomotion --device "$DEVICE" --num-envs $((e / ${ENV_DIV:-1})) \
      --iterations "$k" --seed "$i" --log-dir "$W/sbs_${n}x$e/$i" > "$L/sbs_${n}x${e}_$i.log" 2>&1 &
  done; wait
  python3 - "$W/sbs_${n}x$e" "$n" "$e" <<'PY' | tee -a "$L/side_by_side.jsonl"
import json, pathlib, sys
from warpadv.campaign.ledger import side_by_side
d, n, e = pathlib.Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
runs = [json.loads(p.read_text()) for p in sorted(d.glob("*/summary.json"))]
together = side_by_side([{"run": "sbs", "seed": i, "chunks": [s]} for i, s in enumerate(runs)])
alone = round(runs[0]["env_steps_per_s"]) if len(runs) == 1 else 0  # one process: its own rate
print(json.dumps({"processes": n, "num_envs": e, "finished": len(runs),
                  "per_process": [round(s["env_steps_per_s"]) for s in runs],
                  "aggregate_env_steps_per_s": together[0]["aggregate_env_steps_per_s"] if together else alone}))
PY
}
cuda_test() {  # the CUDA PPO test: the graph's capture, and its replay under torch's sync checking
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
  timeout 120 python3 -m pytest -q -rP -p no:cacheprovider tests/test_ppo_recurrent.py -k cuda > "$L/ppo_cuda_test.log" 2>&1
  grep -h "largest gap" "$L/ppo_cuda_test.log"; tail -3 "$L/ppo_cuda_test.log"
}
for stage in "$@"; do case $stage in
  cudatest) cuda_test ;;
  grubench)
    timeout "$(left 30)" python3 benchmarks/ppo_update_bench.py --device cuda --envs 4096 --iters 4 \
      --stages stage2_gru --variants stock stock_tf32 fast_graph fast_graph_tf32 --out "$L/ppo_update_gru.json" \
      > "$L/ppo_update_gru.log" 2>&1
    cp "$L/ppo_update_gru.json" "$OUT/" 2>/dev/null; tail -4 "$L/ppo_update_gru.log" ;;
  checks)
    cuda_test
    timeout "$(left 30)" python3 scripts/bench.py --device cuda --num-envs 4096 --steps 100 --iterations 4 \
      --out "$L/bench.json" > "$L/bench.log" 2>&1; cp "$L/bench.json" "$W/" 2>/dev/null
    grep -A12 "^device:" "$L/bench.log" || tail -5 "$L/bench.log" ;;
  sbs)
    for cfg in "2 4096" "4 4096" "1 8192"; do sbs $cfg ${SBS_ITERS:-40}; done
    python3 - "$L/side_by_side.jsonl" "$W/bench.json" <<'PY' | tee "$W/stage1_rows"
import json, sys
runs = {(r["processes"], r["num_envs"]): r for r in map(json.loads, open(sys.argv[1]))}
try:
    single = next(r["train"] for r in json.load(open(sys.argv[2]))["rows"] if r["task"] == "locomotion")
except (OSError, StopIteration):
    single = None
two = runs.get((2, 4096), {}).get("aggregate_env_steps_per_s", 0)
# two seeds side by side only where they beat one process by 30%: each then runs at 65% of its lone speed or more
# The second process is the tuned walker on the fixed terrain: the reward-set A/B decides the campaign's victim.
print("table5:baseline:1 table5:baseline:1:results/campaign-tuned" if single and two >= 1.3 * single
      else "table5:baseline:1")
print(f"single {single}, two side by side {two}", file=sys.stderr)
PY
    ;;
  paper)
    [ -z "${ROWS:-}" ] && [ -s "$W/stage1_rows" ] && ROWS=$(cat "$W/stage1_rows")
    # A machine taken back mid-call returns nothing: its first paper call is short, so a checkpoint comes back early.
    first_end=$(( SECONDS + ${FIRST_PAPER_S:-270} ))
    [ -e "$W/paper_called" ] || END=$(( first_end < END ? first_end : END ))
    touch "$W/paper_called"
    # the GPU's load and memory while the rows share it: what decides how many rows a call runs
    monitor=; if [ "$DEVICE" = cuda ] && command -v nvidia-smi > /dev/null; then
      nvidia-smi --query-gpu=timestamp,utilization.gpu,memory.used,memory.total --format=csv -l 15 \
        >> "$L/gpu_load.txt" 2>&1 & monitor=$!
    fi
    # ROWS_AT_ONCE rows train at a time, the next one starting as one ends, each for what the deadline leaves at its
    # start less ROW_MARGIN_S (PAPER_MIN only shortens it): no row is killed by the call's timeout before its last
    # chunk is recorded, and a row with less than a minute of it left waits for the next call. The margin, measured
    # on an H100 on 2026-12-24 with the kernel cache and two rows at once: 45 s from Python's start to training's,
    # then up to one 25-iteration chunk past the limit (about 17 s of Stage II) and the save, all within the timeout's
    # 20 s before the deadline: 90 s (it was 150, a minute of training lost a call).
    margin=${ROW_MARGIN_S:-90}
    rows=(); for r in ${ROWS:-table5:baseline:1}; do
      while :; do
        alive=(); for pid in "${rows[@]}"; do kill -0 "$pid" 2> /dev/null && alive+=("$pid"); done
        (( ${#alive[@]} < ${ROWS_AT_ONCE:-2} )) && break
        wait -n "${alive[@]}"
      done
      if (( $(left) < margin + 60 )); then echo "$r: $(left) s to the deadline, not started: it waits for the next call"; continue; fi
      minutes=$(python3 -c "print(min(($(left) - $margin) / 60, ${PAPER_MIN:-1e9}))")
      pass=; [[ $r == *@* ]] && pass=${r##*@}
      IFS=: read -r table row seed root <<< "${r%@*}"; root=${root:-$ROOT}; stamp=$(date -u +%Y-%m-%dT%H%M%S)
      log=$L/$(basename "$root")_${table}_${row}_${seed}_$stamp.log  # a call's second paper stage keeps the first's log
      echo "$log $root/console/${stamp}_${table}_${row}_$seed.log.gz" >> "$W/console_logs"
      echo "$r: started at $stamp for $minutes min"
      timeout "$(left 20)" python3 scripts/paper.py "$table" "$row" --root "$root" --device "$DEVICE" --seed "$seed" \
        --time-limit-min "$minutes" ${pass:+--pass "$pass"} ${PAPER_FLAGS:-} > "$log" 2>&1 & rows+=($!)
    done
    for pid in "${rows[@]}"; do wait "$pid" 2> /dev/null; done  # not a bare wait: the monitor never ends
    [ -n "$monitor" ] && kill "$monitor" 2> /dev/null
    for root in results/campaign*; do python3 scripts/paper.py status --root "$root" | tail -10; done ;;
  factors)
    timeout "$(left 20)" python3 scripts/bench.py --device cuda --num-envs 4096 --steps 250 \
      --factors ${FACTORS:-default iterations_10 iterations_4 ls_iterations_10 tolerance_1e-5 njmax_128 njmax_96_nconmax_24} \
      --policy ${POLICY:-assets/policies/locomotion.pt} --out "$L/factors.json" > "$L/factors.log" 2>&1
    grep -A14 "^device:" "$L/factors.log" ;;
  eval)
    rm -rf "$W/report"  # a warm machine keeps /tmp/gpu: no earlier call's report comes back as this one's
    adversary=${ADVERSARY:-assets/policies/adversary.pt}
    if [ ${#eval_policies[@]} -eq 0 ]; then  # EVAL_SET's policies, trained so far, as name and checkpoint lines
      mapfile -t eval_policies < <(python3 - "${EVAL_SET:-stage1}" "$ROOT" "${EVAL_PASS:-}" results/campaign* <<'PY'
import os, sys
from warpadv.campaign.evaluation import stage1_policies, table5_evaluation
eval_set, root, pass_, roots = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
# table5: ROOT's Baseline and finetunes (of EVAL_PASS) trained so far, then Ours' adversary; stage1: every root's
# Stage I of seed 1, then the shipped walker
if eval_set == "table5":
    policies, adversary, left_out = table5_evaluation(root, unfinished=True, pass_=int(pass_) if pass_ else None)
    for line in left_out:
        print(f"eval: {line}", file=sys.stderr)
    if adversary is None and not os.environ.get("ADVERSARY"):
        print("eval: nothing evaluated (or set ADVERSARY)", file=sys.stderr)
        policies = {}
    elif not policies:
        print(f"eval: no table5 policy trained yet under {root}", file=sys.stderr)
    for row, checkpoint in policies.items():
        print(f"eval: {row}: {checkpoint}", file=sys.stderr)
        print(f"{row}\n{checkpoint}")
    if policies and adversary is not None:
        print(f"adversary\n{adversary}")
else:
    for p in stage1_policies(roots):
        if p["parked"]:  # out of the tree this call carries: `paper.py unpark` it before the call to evaluate it
            print(f"eval: {p['label']} ({p['row']}) is parked in commit {p['parked'][:12]}: left out", file=sys.stderr)
            continue
        print(f"{p['row']}\n{p['checkpoint']}")
if eval_set == "stage1":
    print("shipped_tuned\nassets/policies/locomotion.pt")
PY
      )
      n=${#eval_policies[@]}
      if (( n >= 2 )) && [ "${eval_policies[n-2]}" = adversary ]; then  # they face Ours' adversary unless ADVERSARY names another
        [ -n "${ADVERSARY:-}" ] || adversary=${eval_policies[n-1]}; eval_policies=("${eval_policies[@]:0:n-2}")
      fi
    fi
    echo "eval: ${eval_policies[*]} against $adversary"
    (( ${#eval_policies[@]} )) || { echo "eval: no policy to evaluate under $ROOT"; continue; }
    timeout "$(left 30)" python3 scripts/evaluate.py report --policies "${eval_policies[@]}" --device "$DEVICE" \
      --adversary "$adversary" --budget.sim2sim-trials 0 ${EVAL_FLAGS:-} \
      --out "$W/report" > "$L/report.log" 2>&1
    [ -s "$W/report/results.json" ] && tar -C "$W" -czf "$OUT/report.tgz" report
    grep "^\[" "$L/report.log" | grep -v " of [0-9]* steps, [0-9]* s$" || tail -5 "$L/report.log" ;;  # no progress
  cache)
    newer=(); [ -f "$W/cache_carried" ] && newer=(-newer "$W/cache_carried")  # else the machine compiled them all
    echo "kernel cache: $(find ~/.cache/warp -name '*.cubin' | wc -l) CUDA modules, $(find ~/.cache/warp -name '*.cu' \
      "${newer[@]}" | wc -l) of them compiled on this machine" | tee "$L/kernel_cache.txt"
    tar -C ~/.cache -czf - warp | split -b 15M -d - "$OUT/warpcache.tgz.part"; ls -la "$OUT" | grep warpcache ;;
  pack) ;;  # on exit (trap above)
esac; done
