"""narrowpass's Hydra config tree, installed as the package ``narrowpass_conf``.

Shipping the YAML files and prompt templates as package data means a wheel install and
a Ray worker on another node find them with :mod:`importlib.resources`, never through
the source tree (see :func:`narrowpass.compose.conf_dir`).
"""
