"""``python -m rmpc_cli``: the ``rmpc`` command line."""

from rmpc_cli.cli import main

if __name__ == "__main__":
    main()
