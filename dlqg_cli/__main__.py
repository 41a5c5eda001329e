"""``python -m dlqg_cli`` runs the command line."""

from .cli import main

main()
