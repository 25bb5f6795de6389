"""MCAP below the contract: the chunked writer, the streaming reader, and our messages' codec."""
