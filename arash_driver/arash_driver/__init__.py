"""arash_driver: board UDP protocol, driver node, emulated console."""
