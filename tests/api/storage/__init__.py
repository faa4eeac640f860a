"""Tables on disk and on S3: damage, a lost database file, concurrent commits."""
