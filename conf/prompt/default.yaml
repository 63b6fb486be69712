# The prompt (lmpolicy/prompts.py). One template serves SFT, GRPO and evaluation, so a
# policy is always asked the same way it was trained.
template: default.jinja   # Jinja2 file: relative to conf/prompt/, or an absolute path
decimals: 3               # decimal places of every number in the prompt (rounded)
strip_zeros: true         # print 1.5 not 1.500 (one token per digit: shorter prompts)
answer_decimals: 3        # decimals the model is asked for; demonstrations (SFT targets) are written with them
answer_strip_zeros: true  # demonstrations drop trailing zeros (1.5); false writes 1.500, so every row is the same token count
system: "You are a motion planner. You answer with CSV only."  # system message; null: the tokenizer's default
notes:                    # failure-note texts (str.format fields in braces)
  failed: "Note: your last attempt failed first at waypoint {waypoint} ({where}), violation {violation}."
  feasible: "Note: the last attempt was feasible."
  unparsed: "Note: your last attempt could not be parsed ({reason}). Follow the output format exactly."
