"""Command-line tools: the `robot3` console script and its subcommands."""
