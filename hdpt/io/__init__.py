"""The only modules that write files: the summary JSON and the MCAP log."""
