"""Photo registration and texture baking (paper §3.2): cameras from point pairs, binding, the atlas."""
