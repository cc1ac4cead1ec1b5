"""Solids: the clearance erosion of voxel pieces, their B-rep solids, and print-plate layout."""
