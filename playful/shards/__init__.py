"""WebDataset shards: selection (fractions, splits), writer, index, manifest, verify, streaming readers. Not built yet."""
