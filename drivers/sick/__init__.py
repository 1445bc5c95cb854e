"""SICK lidars: LMS1xx (CoLa-A, CoLa-B) and LD-MRS."""
