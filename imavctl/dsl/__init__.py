"""The .imav mission language: grammar, compiler to a TaskGraph, diagnostics."""
