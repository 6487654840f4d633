"""Stereo scans to fused, class-labelled point clouds (paper §IV-A, §IV-B), along the data flow:
`params` → `stereo` → `points` (with `dilation`) → `registration` → `fusion` → `file`,
then `export` (PLY, preview) and `accuracy` (against synthetic truth)."""
