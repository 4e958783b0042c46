"""halftone: composite-ink weights -> one composite per printer dot -> binary separations.

Knows ink sets (names and stacks of physical inks) but not BRDFs.
"""
