# policy=llm (trainer/policies.py)
name: llm               # the policy's registry name
