"""The learned motion prior's data and training: tracklet ends of replayed KITTI sequences with their
ground-truth futures (`data`), and the loss and the optimiser that fit a prior to them (`training`;
docs/motion_prior.md). Above the tracker: it renders scenes and runs the tracker's stages to get its samples."""
