"""Engines run the per-episode work (``uniskill_data.build.EpisodeTask``) over many episodes.

``embedded`` (the default): a local process pool with a bounded window, results in order.
Every engine yields results in unit order, so the writer, and therefore the shards and the
manifest, are identical whatever the engine or worker count.
"""
