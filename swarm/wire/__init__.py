"""The wire: the fleet's key expressions (`keys`) and its messages (`messages`: pydantic models, msgpack encoding).

Everything that crosses Zenoh is built and validated here, once, where bytes arrive
(docs/contract.md, "Keys" and "Messages"). This layer imports nothing else of the project.
"""
