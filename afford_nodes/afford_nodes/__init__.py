"""afford_nodes package."""
