"""One module per ``spcp`` subcommand: ``add_arguments(parser)`` and ``run(args)``."""
