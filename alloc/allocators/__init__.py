"""Allocation methods: one problem form, a registry, compiled kernels and library references."""

from .base import (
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
                   available_allocators,
                   describe_allocators,
                   make_allocator,
                   register,
                   unregister,
)

__all__ = ["AllocationProblem", "AllocationResult", "Allocator", "CompiledAllocator",
           "register", "unregister", "available_allocators", "describe_allocators",
           "make_allocator",
           "OK", "AT_BOUND", "FALLBACK", "SINGULAR", "NONFINITE", "STATUS_NAMES"]
