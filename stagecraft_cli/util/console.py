"""Human output goes to stderr; machine output (JSON) to stdout."""

from rich.console import Console

err_console = Console(stderr=True)
