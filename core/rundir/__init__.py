"""The run directory: ``results.RunStore``, the only owner of its layout, the
mission records, and the lock and claim of a directory novelmap writes."""
