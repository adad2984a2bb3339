"""`python -m heightmesh` runs the command line."""
from heightmesh.cli import console_main

if __name__ == "__main__":  # pragma: no cover
    console_main()
