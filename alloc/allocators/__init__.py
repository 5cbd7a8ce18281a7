"""Allocation methods: one problem form, a registry, compiled kernels and library references.

The built-in methods are in :mod:`.builtin` (listed by import string in :mod:`.catalog`),
their compiled kernels in :mod:`.kernel` (the planar loops' fixed 2-row ones) and
:mod:`.general` (any m x n); the library-backed references, one module per library
(:mod:`.osqp_`, :mod:`.qpsolvers_`, :mod:`.cvxpy_`, sharing :mod:`.library`), are imported
only when first built.  The standalone API (``tiltalloc.allocate``, ``allocate_many``) is
:mod:`.api`; the files of ``tiltalloc allocate`` are read by :mod:`.problem_file`.
"""

from .base import (
    ALL_LOOPS,
    AT_BOUND,
    FALLBACK,
    NONFINITE,
    OK,
    SINGULAR,
    STATUS_NAMES,
    AllocationProblem,
    AllocationResult,
    Allocator,
    CompiledAllocator,
    Registration,
    available_allocators,
    check_allocator_arg,
    describe_allocators,
    make_allocator,
    register,
    registrations,
    unregister,
)

__all__ = ["AllocationProblem", "AllocationResult", "Allocator", "CompiledAllocator",
           "Registration", "register", "unregister", "registrations", "available_allocators",
           "describe_allocators", "make_allocator", "check_allocator_arg", "ALL_LOOPS",
           "OK", "AT_BOUND", "FALLBACK", "SINGULAR", "NONFINITE", "STATUS_NAMES"]
