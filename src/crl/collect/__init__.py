"""Collection: a behaviour policy flies the simulator while every instant is rendered once per
obstacle variant and written to a paired HDF5 dataset (see ``crl.data``)."""

from crl.collect.runner import CollectResult, collect

__all__ = ["CollectResult", "collect"]
