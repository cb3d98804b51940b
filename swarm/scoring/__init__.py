"""Scoring a run: what an observer saw of it (`runlog`), its metrics (`metrics`) and its figure (`plots`).

`swarm sim`, `swarm launch`, a recording read back and a what-if re-flight all fill the same record
of a run, so one function scores them all (docs/contract.md, "Metrics").
"""
