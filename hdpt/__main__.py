from hdpt.cli import entry

entry()
