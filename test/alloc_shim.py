"""A counting malloc for the real-time tests: a C shim compiled here and preloaded with
LD_PRELOAD into a fresh interpreter. It counts the calling thread's malloc/calloc/realloc/
memalign calls (a thread-local counter, ``arash_alloc_count()``), which the native probes read
around code that must not allocate."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

SHIM = r"""
#define _GNU_SOURCE
#include <stddef.h>
#include <errno.h>
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void __libc_free(void *);
extern void *__libc_memalign(size_t, size_t);
static __thread long count __attribute__((tls_model("initial-exec")));
long arash_alloc_count(void) { return count; }
void *malloc(size_t n) { ++count; return __libc_malloc(n); }
void *calloc(size_t a, size_t b) { ++count; return __libc_calloc(a, b); }
void *realloc(void *p, size_t n) { ++count; return __libc_realloc(p, n); }
void free(void *p) { __libc_free(p); }
void *memalign(size_t a, size_t n) { ++count; return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { ++count; return __libc_memalign(a, n); }
int posix_memalign(void **out, size_t a, size_t n) {
  ++count;
  void *p = __libc_memalign(a, n);
  if (p == NULL) return ENOMEM;
  *out = p;
  return 0;
}
"""


def build_shim(folder: Path) -> Path:
    """Compile the shim into ``folder``; its path, for LD_PRELOAD."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    assert compiler is not None, (
        "a C compiler is needed (ros_ws/setup.sh requires one for the native core)"
    )
    shim = folder / "count_malloc.so"
    source = folder / "count_malloc.c"
    source.write_text(SHIM)
    subprocess.run([compiler, "-O2", "-shared", "-fPIC", "-o", str(shim), str(source)], check=True)
    return shim
