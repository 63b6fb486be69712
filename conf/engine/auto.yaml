# The generation engine of GRPO rollouts, `eval policy=llm` and the SFT note refresh
# (lmpolicy/engines.py: EngineConfig holds the same defaults).
# engine=auto (this file): vLLM on a CUDA device when it is installed, else HF. On a CPU
# the HF sampler stays the default (start-up 13-35 s, a second copy of the base, no CPU
# kernel for the tiny test model); engine=vllm asks for vLLM anywhere: on a 2-core AVX2 CPU
# it samples GRPO steps 1.35x and evaluates 3.5x faster (bench/results/grpo.json).
name: auto                    # auto | hf | vllm
weight_sync: merged           # vllm: merged (W + scale BA pushed into the running engine; fast on CPU) | lora (a LoRARequest per version; large models on GPUs)
max_model_len: 2048           # vllm: prompt + answer tokens per sequence (KV cache is sized for it)
max_num_batched_tokens: 8192  # vllm: tokens per engine step; >= max_model_len so no prefill is chunked (per-task seeds need it on vLLM-CPU)
max_lora_rank: 16             # vllm, weight_sync=lora: largest adapter rank served (an adapter above it is refused)
kv_cache_gb: 1.0              # vllm on a CPU: GiB of KV cache (VLLM_CPU_KVCACHE_SPACE)
gpu_memory_utilization: 0.4   # vllm on a GPU: share of GPU memory for weights + KV cache (the learner needs the rest)
enforce_eager: true           # vllm: no torch.compile / CUDA graphs (start-up ~10 s instead of 1-2.5 min on 2 CPU cores)
