"""The operator console: human reward, adjustable autonomy and fleet control over Zenoh.

``ConsoleClient`` (client.py) is the command layer; ``gpp console`` (cli.py) exposes it as
scriptable subcommands, a scripted human (scripted.py) and a curses terminal UI (tui.py).
See README.md for the semantics of human reward.
"""


def web_url(web_port: int, grpc_port: int, host: str = "127.0.0.1") -> str:
    """The web viewer's address for a recording served on these ports (public entry point
    for the launcher; the recorder owns the format)."""
    from operator_console.recorder import web_url as url

    return url(web_port, grpc_port, host)
