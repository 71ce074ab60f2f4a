"""Use cases on top of the storage layer; every mutating call commits before it returns."""
