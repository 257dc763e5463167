"""Research probes: one-off experiments over the `bge` package, each answering one question
(research/README.md lists them with their commands and results). Run one from the
repository's root as `python -m research.NAME`; they are not part of the installed package."""
