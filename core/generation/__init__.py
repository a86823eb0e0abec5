"""Generation: a loaded model folder -> sampled token slots -> decoded SMPL-X body (and finger) rotations, with beat search and the speech-activity gain."""
