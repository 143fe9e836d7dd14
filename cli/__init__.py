"""The ``gpp`` entry point: the composition root that wires every package's subcommands.

One module per job imports its subcommands explicitly (``cli.main``); nothing is looked
up by name, so a subcommand that fails to import fails loudly. No other package imports
this one (tests/test_layering.py).
"""
