"""``python -m uwrange``: the same command line as the ``uwrange`` script."""

from uwrange.cli import main

if __name__ == "__main__":
    main(prog_name="uwrange")
