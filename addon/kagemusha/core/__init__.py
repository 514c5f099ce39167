"""Plain-Python logic of the Kagemusha add-on.

Nothing in this package may import ``bpy``: it is tested with a normal
Python interpreter and reused by command-line tools.
"""
