# The four Table I ablations and the feelworld-eval run that compares them, shared by
# compare_ablations_cpu.sh and compare_ablations_gpu.sh (sourced, not run). The sourcing script
# sets OUT, REPO and TAC (the pretrained tactile encoder) and defines `train <ablation> <flags...>`.

train_ablations() {  # those that read touch use the pretrained encoder; the last two plan on vision alone
  train full --policy.tactile_encoder="$TAC"
  train no_gate --policy.tactile_encoder="$TAC"
  train no_hierarchical --policy.tactile_encoder="$TAC" --policy.planner_cost=visual_only
  train visual_only --policy.planner_cost=visual_only
}

ckpt() { echo "$OUT/train_$1/checkpoints/last/pretrained_model"; }

eval_ablations() {  # eval_ablations <dataset folder> <more feelworld-eval flags...>
  local data="$1"; shift
  feelworld-eval --policy-path "$(ckpt full)" "$(ckpt no_gate)" "$(ckpt no_hierarchical)" "$(ckpt visual_only)" \
    --names full no_gate no_hierarchical visual_only --dataset-root "$data" --repo-id "$REPO" --out "$OUT/eval" \
    --decoder "$OUT/decoder/visual_decoder.safetensors" \
    --tactile-decoder "$OUT/tactile/tactile_decoder.safetensors" "$@"
}
