"""The `fusionloc` command line (`cli`)."""
