# policy=expert (narrowpass/eval/policies.py)
name: expert               # the policy's registry name
