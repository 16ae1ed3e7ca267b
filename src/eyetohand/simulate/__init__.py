"""Virtual cells and rendered target images with known ground truth."""
