"""What an agent knows of the world: the other agents it heard (`neighbourhood`) and the obstacles (`obstacles`).

Pure data structures over arrays, fed from the wire; no I/O, no clock of their own.
"""
