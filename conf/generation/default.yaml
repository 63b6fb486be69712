# How answers are generated (lmpolicy/generation.py: generate). Greedy by default (evaluation);
# GRPO and pass@k use do_sample=true.
do_sample: false          # false: greedy; true: sample with temperature / top_p / top_k
temperature: 1.0          # sampling temperature (> 0), used when do_sample=true
top_p: 1.0                # nucleus sampling mass in (0, 1]; 1: off
top_k: 0                  # keep the k most likely tokens; 0: off
repetition_penalty: 1.0   # 1: off
seed: 0                   # sampling seed (with the batch index): same call, same samples
max_new_tokens: auto      # auto: header + rows x tokens_per_row + margin_tokens; or an integer
tokens_per_row: null      # null: measured on the tokenizer with a row like -12.345,-12.345,-3.142
margin_tokens: 16         # slack on top of the auto budget (end of turn, a stray digit)
batch_size: 8             # sequences per generate call (prompts x samples); lower it if memory is short
prefill: null             # text put at the start of the answer (e.g. "x,y,phi\n"); part of the returned text
exact_rows: false         # true: structured decoding of the row count (header + exactly K x openings rows, then end of turn); off: Parse measures the model
