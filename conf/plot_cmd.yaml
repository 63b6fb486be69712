# `narrowpass plot scenes=FILE.jsonl out=FIG.png`
scenes: ???          # JSONL scene file to draw
out: scenes.png      # figure path (.png or .pdf)
n: 6                 # how many scenes (from the top of the file)
columns: 3           # figure columns
