"""Takes on an armature: their tags, actions and NLA layers, rotation modes, take operators and Bake to Action."""
