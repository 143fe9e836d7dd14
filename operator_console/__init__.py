"""The operator console: human reward, adjustable autonomy and fleet control over Zenoh.

``ConsoleClient`` (client.py) is the command layer; ``gpp console`` (cli.py) exposes it as
scriptable subcommands, a scripted human (scripted.py) and a curses terminal UI (tui.py).
See README.md for the semantics of human reward.
"""
