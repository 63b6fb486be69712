# Any local Hugging Face causal-LM folder, e.g. Llama-3.1-8B-Instruct (the paper's model):
# `model=hf model.path=/models/Llama-3.1-8B-Instruct`. Weights load through safetensors only;
# nothing is downloaded.
source: hf          # smollm2 | hf | tiny
path: ???           # the model folder (config.json, *.safetensors, tokenizer files)
dtype: auto         # auto (bf16 where it is fast: a GPU with bf16, a CPU with AMX / AVX512_BF16; else float32; lmpolicy/precision.py) | float32 | bfloat16 | float16
device: auto        # auto (cuda if available, else cpu) | cpu | cuda | cuda:N
adapter: null       # a peft LoRA adapter folder loaded on top (adapter_model.safetensors)
