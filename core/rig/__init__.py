"""Rigs: retargeting SMPL-X motion to any armature's rest pose, bone-name detection, bone-map files and the bundled presets."""
