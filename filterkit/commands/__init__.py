"""What the ``filterkit`` subcommands print; ``filterkit.cli`` only parses and dispatches."""
