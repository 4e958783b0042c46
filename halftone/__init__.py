"""halftone: composite-ink weights -> one composite per printer dot -> binary separations.

Knows ink sets (names and stacks of physical inks) but not BRDFs.
"""

from .folder import (SeparationFolder, SeparationFolderError, iter_bands, read_job,
                     read_separations, write_separations)

__all__ = ["SeparationFolder", "SeparationFolderError", "iter_bands", "read_job",
           "read_separations", "write_separations"]
