"""pytest plugin of the HIL suite (filled in by the HIL-suite issue)."""
