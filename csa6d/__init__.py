"""csa6d package."""
