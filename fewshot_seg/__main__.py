"""`python -m fewshot_seg ...` is the CLI; torchrun launches training through it."""

from fewshot_seg.cli.main import main

if __name__ == "__main__":
    main()
