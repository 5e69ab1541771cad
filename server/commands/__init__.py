"""One module per `tar-gcs` subcommand: each has `register(subparsers)` and `run(args) -> int`."""
