"""The test suite (a package, so the golden cases import as ``tests.golden.cases``)."""
