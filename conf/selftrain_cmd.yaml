# `narrowpass selftrain data=TRAIN adapter=DIR out=OUT`: self-training on what verifier-guided
# decoding finds (expert iteration / rejection-sampling fine-tuning). Each round: guided decoding
# (decoding=guided) on a fresh slice of the training scenes, the feasible plans it found become
# SFT data, `narrowpass sft` continues the adapter on them, and plain decoding of the new adapter
# is measured on the validation scenes. Resumable like the pipeline (OUT/stages.json).
data: ???                  # training scenes (demos JSONL from `narrowpass demos`; only the scenes are used)
adapter: ???               # the adapter the first round starts from (an `sft` or `grpo` adapter folder)
out: runs/selftrain        # OUT/round-N/{scenes.jsonl, search/, found.jsonl, sft/}, OUT/eval/, OUT/selftrain.json
val: null                  # validation scenes (JSONL): plain decoding of the start and of every round's adapter (null: no evaluation)
rounds: 2                  # self-training rounds
scenes_per_round: 40       # training scenes searched per round: round N takes the N-th slice of data
guided_budget: 64          # sampled blocks per scene of the search (decoding.budget)
guided_overrides: []       # more decoding.* settings of the search, e.g. ['decoding.n=4']
sft_preset: cpu            # sft=<preset> of each round's fine-tuning
sft_epochs: 2              # epochs over the round's found plans
sft_overrides: []          # more sft.* settings, e.g. ['sft.lr=1e-3']
canonical: false           # rewrite the found plans into canonical rows first (narrowpass augment canonical=true; round-N/canon), like canonical demonstrations
canonical_x: nearest       # x of those rows (augment canonical_x): nearest | exact; match the start adapter's demonstrations (the shipped adapter: exact)
canonical_turns: joint     # turn rows on the passage (augment canonical_turns): joint | split; match the start adapter's demonstrations (the shipped adapter: split)
replay: null               # demonstrations JSONL trained on beside each round's found plans (e.g. the start adapter's own data); null: the found plans alone
replay_limit: null         # at most this many replayed demonstrations, the first ones (null: all)
found_repeat: 1            # each found plan this many times in a round's data with replay (a few dozen finds beside hundreds of demonstrations)
replay_control: false      # also train the same SFT on the replay alone (round-N/sft-replay, eval/round-N-replay): what the found plans add, apart from more epochs
llm_prompt: compact        # prompt of every model step (the adapter's own card decides when null)
llm_engine: vllm           # vllm | hf (vllm falls back to hf where it is not installed)
model_overrides: []        # model settings of every model step, e.g. ['model=tiny'] for a smoke run
threads: 2                 # torch threads of each evaluation
hydra:                     # used by -m only (a sweep: Hydra's sweeper and launcher run the command once per run)
  sweep:
    dir: ${out}/multirun   # Hydra's record of the sweep: multirun.yaml, and N/.hydra/overrides.yaml for run N
    subdir: ${hydra.job.num}
