"""A CiA 402 drive double on canopen's LocalNode; see :mod:`tests.doubles.canopen.cia402`."""
