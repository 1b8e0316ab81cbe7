"""Interactive viewers and the trajectory editor (ipywidgets + meshcat)."""
