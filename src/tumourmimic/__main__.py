"""``python -m tumourmimic``: the same command line as the ``tumourmimic`` script."""

from tumourmimic.cli import main

if __name__ == "__main__":
    main()
