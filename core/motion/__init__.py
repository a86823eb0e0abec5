"""Motion data: rotations, the SMPL-X skeleton, motion clips and files, the frame / slot grid, body masks, the relaxed hand pose, weight shifts and feature normalisation."""
