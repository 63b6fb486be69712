# Process-wide runtime settings (geomjax.runtime), applied by every command.
compile_cache: auto   # JAX persistent compilation cache: auto (~/.cache/narrowpass/jax), a folder, or null (off)
