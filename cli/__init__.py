"""The ``uwdepth`` command line (installed as :mod:`uwdepth.cli`). Parses arguments, calls
:mod:`uwprior` / :mod:`uwdepth.refine`, writes files. One small module per subcommand."""
