"""One module per `phri` subcommand, each with add_parser(subparsers) and run(args)."""
