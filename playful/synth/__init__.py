"""The embedded synthetic GoPro world: play and task recordings with exact ground truth."""
