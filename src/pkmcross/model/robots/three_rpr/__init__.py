"""The planar 3-RPR."""
