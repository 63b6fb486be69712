# policy=certificate (narrowpass/eval/policies.py): the expert's certified plan stored with each
# scene, scored like any answer; the expert row without re-planning (~5 s a scene on 2 cores)
name: certificate            # the policy's registry name
