"""Documentation and the development tools that regenerate it (not part of the installed package)."""
