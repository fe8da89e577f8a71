"""The robots: one folder each (numpy model and its compiled twin)."""
