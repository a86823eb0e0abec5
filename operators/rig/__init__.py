"""The armature side: the SMPL-X armature, bone maps, linked rigs, pelvis weight shifts and Add Armature."""
