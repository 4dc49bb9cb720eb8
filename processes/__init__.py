"""The rig's processes: one folder each, a pure core plus a thin bus adapter."""
