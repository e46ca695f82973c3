"""Visual inspection of built datasets in Rerun."""
