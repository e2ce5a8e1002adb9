"""``python -m cacto_cli`` runs the CLI."""

from cacto_cli.app import main

main()
