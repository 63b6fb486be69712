# policy=llm (narrowpass/eval/policies.py)
name: llm               # the policy's registry name
