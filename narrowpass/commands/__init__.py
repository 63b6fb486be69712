"""One module per ``narrowpass`` command; :mod:`narrowpass.cli` registers them."""
