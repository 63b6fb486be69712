# GRPO rollout workers (rollout_workers/: sample G completions per prompt, score them with
# the shared verifier). trainer/grpo.py: RolloutConfig mirrors every field.
num_workers: 2             # Ray actors that sample and score; 0: one worker inside the learner's process (no Ray)
cpus_per_worker: null      # Ray logical CPUs per actor (fractions allowed); null: cluster CPUs / (workers + 2), at most 1
threads: 1                 # torch threads per Ray worker (the in-process worker uses the learner's grpo.threads)
batch_size: 0              # sequences per decode batch; 0: one task (its G samples) per batch (bit-reproducible)
max_restarts: 3            # dead or hung workers replaced per rollout call before the step fails
prefill: null              # text put after the assistant header (e.g. "x,y,phi\n"); trained and scored as part of the answer
reward_fn: null            # module:function (text, scene) -> float that replaces the verifier's reward (tests, experiments)
