"""`python -m scantalk_addon batch`: many lines at once on Dask — the manifest, the plan (resumable records),
one task per row, the run with its progress, the report, and the allocator fix for Dask's workers.

May import: `pipeline` and everything below it. Dask and tqdm are imported only here, and only when a batch
runs (a CLI extra, not a dependency of the extension).
"""
