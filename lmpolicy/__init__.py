"""The policy layer: a language model that answers a scene with waypoints.

Below both the trainers and the rollout workers, above the geometry (``geomjax``):

* :mod:`lmpolicy.model_config`: ``model.*`` / ``generation.*`` settings, device and dtype;
* :mod:`lmpolicy.gguf_cache`: SmolLM2 from its GGUF file, converted once into a cached folder;
* :mod:`lmpolicy.loading`: loading a model (and a LoRA adapter on top);
* :mod:`lmpolicy.chat`: chat format, stop tokens, token budgets;
* :mod:`lmpolicy.generation`, :mod:`lmpolicy.sampling`, :mod:`lmpolicy.engines`: generation
  with the HF model (greedy, or G samples with per-task random streams) or vLLM;
* :mod:`lmpolicy.prompts`, :mod:`lmpolicy.parsing`: the prompt and the strict CSV parser;
* :mod:`lmpolicy.answer_scoring`: answer text -> parse -> densify -> verify -> reward;
* :mod:`lmpolicy.lora`, :mod:`lmpolicy.frozen_prefix`: LoRA adapters and the frozen layers below them;
* :mod:`lmpolicy.precision`: which precision is fast on this machine.
"""

import os

# No hub access, ever: set before transformers is imported through any module of the layer.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
