"""Golden regression values and the cases they come from."""
