"""One module per `lander-hil` subcommand (see lander_hil/cli.py for the contract)."""
