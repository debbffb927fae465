"""Sans-IO link emulation (issue 3)."""
