"""arash_control: controllers and trajectories of the console."""
