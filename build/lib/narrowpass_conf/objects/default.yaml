# Object models shared by the ID and OOD scene sets (metres; body frame, long axis on x).
bar:
  length: 1.4          # extent along the body x axis
  width: 0.3           # extent along the body y axis
I:
  stem_length: 1.6     # end to end, bars included
  stem_width: 0.2      # thickness of the stem
  long_bar: 1.0        # cross bar at the +x end (the wide end)
  short_bar: 0.6       # cross bar at the -x end
  bar_width: 0.2       # thickness of both cross bars
T:
  top_length: 1.0      # cross bar, spans body y at the +x end
  top_width: 0.2       # its thickness along x
  stem_length: 1.0     # stem towards -x
  stem_width: 0.2      # stem thickness
L:
  long_leg: 1.3        # leg along body x
  short_leg: 0.7       # leg along body y at the -x end
  width: 0.2           # thickness of both legs
