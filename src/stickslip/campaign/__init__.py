"""Monte Carlo campaigns: the store (schema, manifest, lock, checksums), batches of
realizations and the workers that run them."""
