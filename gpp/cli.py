"""``python -m gpp.cli`` keeps working for scripts written before the entry point moved to
the ``cli`` package (the ``gpp`` script itself is ``cli.main:main``)."""

if __name__ == "__main__":
    import sys

    from cli.main import main

    sys.exit(main())
