# policy=expert (trainer/policies.py)
name: expert               # the policy's registry name
