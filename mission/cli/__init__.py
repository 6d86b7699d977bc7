"""The `rendezvous` command line: `main` dispatches to one function per command."""
