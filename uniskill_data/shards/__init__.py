"""Shards and the manifest: the on-disk layout of a built dataset (see ``layout.py``)."""
