#!/usr/bin/env bash
# The leaderboard's entries for the results files committed before entries existed: each
# line is the `cortexmt-leaderboard submit` that put a results file into its entry (the
# files are already in place, so submit only checks them and writes the manifests). Kept as
# the record of how leaderboard/entries/*.json were made; new entries are made by their own
# `submit` commands. Run from the repository root with the venv on PATH.
set -euo pipefail
S=leaderboard/submissions
PAPER=https://pierremarza.github.io/projects/task_conditioned_adaptation/
submit() { cortexmt-leaderboard submit "$@" --no-render >/dev/null; }
seeds() {  # seeds ENTRY PATTERN(with %s for the seed) ARGS...: seeds 0-2 of one recipe
    local entry="$1" pattern="$2"; shift 2
    for s in 0 1 2; do submit "$(printf "$pattern" "$s")" --entry "$entry" "$@"; done
}

# --- headline, known tasks
seeds single-task-cls "$S/single-task-cls/s%s-test-30ep.json" --link "$PAPER" \
    --title "Single-task policies (a)" \
    --description "one MLP per task on the frozen cpu-scale ViT's CLS token, behaviour-cloned"
seeds multi-task-frozen "$S/adapters/no-adapters-s%s-test-30ep.json" --link "$PAPER" \
    --title "Multi-task, frozen ViT (b)" \
    --description "one policy for all tasks on the frozen ViT's aggregated tokens and a task embedding"
seeds task-conditioned-adapters "$S/adapters/c-middle-c-top-last4-s%s-test-30ep.json" \
    --link "$PAPER" --title "Task-conditioned adapters (f)" \
    --description "conditioned middle adapters (last 4 blocks) and top adapter in the frozen ViT"
# --- references
submit "$S/expert/test-100ep.json" --entry expert --role reference --link ../envs/experts/ \
    --title "Expert" --description "the shipped experts (scripted, planner, SAC), reading simulator state"
submit "$S/random/test-100ep.json" --entry random --role reference --link ../policies/random.py \
    --title "Random" --description "uniform random actions"
submit "$S/expert/test-unknown-100ep.json" --entry expert-unseen --role reference \
    --link ../envs/experts/ --title "Expert" --description "the shipped MetaWorld experts, reading simulator state"

# --- headline, unseen tasks (the method's weights, adapted from 5 demos)
seeds te-search-5 "$S/adapters/c-middle-c-top-last4-s%s-te-search-5demos-test-20ep.json" \
    --link "$PAPER" --title "Task-embedding search (f), 5 demos" \
    --description "(f) adapted by optimising only the task embedding on 5 demos; no weight changes"
seeds finetune-5 "$S/adapters/c-middle-c-top-last4-s%s-finetune-5demos-test-20ep.json" \
    --link "$PAPER" --title "Fine-tuning (f), 5 demos" \
    --description "(f) with its trained weights fine-tuned per unseen task on 5 demos"

# --- ablations of the method (Table 1 rows (c)-(h), the appendix, the demo sweep)
submit "$S/adapters/nc-middle-last4-s0-test-30ep.json" --entry nc-middle --role ablation \
    --link "$PAPER" --title "(c) unconditioned middle adapters" --description "(b) with middle adapters that do not see the task"
seeds c-middle "$S/adapters/c-middle-last4-s%s-test-30ep.json" --role ablation --link "$PAPER" \
    --title "(d) conditioned middle adapters" --description "(b) with task-conditioned middle adapters, no top adapter"
submit "$S/adapters/c-middle-nc-top-last4-s0-test-30ep.json" --entry c-middle-nc-top --role ablation \
    --link "$PAPER" --title "(e) (d) + unconditioned top adapter" --description "(d) with a top adapter that does not see the task"
seeds random-embedding "$S/adapters/c-middle-c-top-last4-s%s-e-random-test-30ep.json" \
    --role ablation --link "$PAPER" --title "(g) (f) with a random embedding" \
    --description "the method's weights given a random task embedding: does the policy follow e?"
seeds other-task-embedding "$S/adapters/c-middle-c-top-last4-s%s-e-random-learned-test-30ep.json" \
    --role ablation --link "$PAPER" --title "(h) (f) with another task's embedding" \
    --description "the method's weights given a randomly picked learned embedding"
submit "$S/adapters/policy-without-e-last4-s0-test-30ep.json" --entry policy-without-e --role ablation \
    --link "$PAPER" --title "(f) without e in the policy" --description "appendix: the policy does not read the task embedding"
submit "$S/adapters/cls-last4-s0-test-30ep.json" --entry cls-token --role ablation --link "$PAPER" \
    --title "(f) on the CLS token" --description "appendix: the CLS token instead of the aggregated patch tokens"
submit "$S/adapters/c-top-only-s0-test-30ep.json" --entry c-top-only --role ablation --link "$PAPER" \
    --title "conditioned top adapter only" --description "appendix: (f) without middle adapters"
for demos in 1demo 2demos 10demos 25demos; do
    submit "$S/adapters/c-middle-c-top-last4-s0-te-search-$demos-test-20ep.json" \
        --entry "te-search-${demos%demo*}" --role ablation --link "$PAPER" \
        --title "Task-embedding search (f), ${demos%demo*} demo(s)" \
        --description "the te-search of the headline entry from another number of demos"
done
cortexmt-leaderboard render
