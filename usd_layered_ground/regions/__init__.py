"""A bake split into regions: region files, their merge, and region tasks on a Dask cluster."""
