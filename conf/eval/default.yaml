# Evaluation harness settings (narrowpass/eval/harness.py).
batch_size: 8          # scenes asked of the policy at once (the llm policy generates them as one batch)
retries: 0             # verifier-feedback retries: a failed answer is asked again with its failure note (text policies)
save_states: false     # also write the dense states of every scene into scenes.jsonl
figures: 3             # best and worst scenes drawn per policy (0: no figures)
limit: null            # evaluate only the first N scenes of the file
tolerant_parse: false  # strip code fences / prose before parsing; never for reported Parse % (off)
label: null            # folder and table row name (default: the policy name; llm+adapter for an adapter)
merge_adapter: true    # fold a LoRA adapter into the base weights before answering (inference only: same answers up to float rounding; measured 15-20% faster greedy decoding on a 2-core CPU)
threads: 0             # torch CPU threads of this process (0: every core); 1 when another model process shares the machine (two that use every core run 10-20x slower)
