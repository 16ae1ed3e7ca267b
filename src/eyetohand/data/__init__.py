"""Point pairs (:mod:`.pairs`: reading, checking, the pairs type) and the bundled datasets."""
