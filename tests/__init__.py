"""The test suite is a package so that test files in different folders may share a basename
(pytest's default import mode needs packages for that) and import their helpers relatively."""
