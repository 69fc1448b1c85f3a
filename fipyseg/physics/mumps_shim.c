/*
 * A small C interface to sequential MUMPS, loaded by fipyseg.physics.mumps
 * through ctypes.
 *
 * It hides MUMPS's control structure, whose layout depends on the MUMPS
 * version: compiled against the installed headers, it is right for that
 * version. One handle holds one sparsity pattern: the analysis (ordering and
 * symbolic factorisation) is done once, at creation; each factorisation
 * takes new values in the same pattern. Double precision (dmumps).
 *
 * Build (the Makefile does it; Debian/Ubuntu: apt-get install libmumps-seq-dev):
 *   cc -O2 -shared -fPIC -I/usr/include/mumps_seq mumps_shim.c -o libfipyseg_mumps.so \
 *      -ldmumps_seq -lmumps_common_seq -lpord_seq -lmpiseq_seq
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "dmumps_c.h"

#define ICNTL(I) icntl[(I) - 1]
#define INFOG(I) infog[(I) - 1]
#define JOB_INIT -1
#define JOB_END -2
#define USE_COMM_WORLD -987654

typedef struct {
    DMUMPS_STRUC_C id;
    MUMPS_INT *irn, *jcn;
    double *a;
    int64_t nnz;
    int factorised;
} fsm_handle;

const char *fsm_version(void) { return MUMPS_VERSION; }

/* The last INFOG(1) and INFOG(2) of a handle (MUMPS's error code and its detail). */
void fsm_info(const fsm_handle *h, int *info) {
    info[0] = h->id.INFOG(1);
    info[1] = h->id.INFOG(2);
}

void fsm_destroy(fsm_handle *h) {
    if (h == NULL) return;
    h->id.job = JOB_END;
    dmumps_c(&h->id);
    free(h->irn), free(h->jcn), free(h->a), free(h);
}

/*
 * A handle for the n x n pattern of nnz entries (rows irn, columns jcn,
 * 0-based), analysed at once. perm: the pivot order (perm[k] = the unknown
 * eliminated k-th, 0-based), or NULL for MUMPS's own ordering. NULL if the
 * memory could not be allocated; otherwise check fsm_info for the analysis.
 */
fsm_handle *fsm_create(int n, int64_t nnz, const int *irn, const int *jcn, const int *perm) {
    fsm_handle *h = calloc(1, sizeof(fsm_handle));
    if (h == NULL) return NULL;
    h->irn = malloc(sizeof(MUMPS_INT) * (size_t)nnz);
    h->jcn = malloc(sizeof(MUMPS_INT) * (size_t)nnz);
    h->a = calloc((size_t)nnz, sizeof(double));
    MUMPS_INT *perm_in = perm != NULL ? malloc(sizeof(MUMPS_INT) * (size_t)n) : NULL;
    if (h->irn == NULL || h->jcn == NULL || h->a == NULL || (perm != NULL && perm_in == NULL)) {
        free(h->irn), free(h->jcn), free(h->a), free(perm_in), free(h);
        return NULL;
    }
    for (int64_t k = 0; k < nnz; k++) {
        h->irn[k] = irn[k] + 1;
        h->jcn[k] = jcn[k] + 1;
    }
    h->nnz = nnz;
    h->id.comm_fortran = USE_COMM_WORLD;
    h->id.par = 1;
    h->id.sym = 0;
    h->id.job = JOB_INIT;
    dmumps_c(&h->id);
    /* no output; ordering given or MUMPS's choice; no column permutation from the
       values (the analysis stays structural, so a factorisation depends on its own
       values only); row and column scaling computed at each factorisation */
    h->id.ICNTL(1) = -1;
    h->id.ICNTL(2) = -1;
    h->id.ICNTL(3) = -1;
    h->id.ICNTL(4) = 0;
    h->id.ICNTL(6) = 0;
    h->id.ICNTL(7) = perm != NULL ? 1 : 7;
    h->id.ICNTL(8) = 7;
    h->id.n = n;
    h->id.nnz = nnz;
    h->id.irn = h->irn;
    h->id.jcn = h->jcn;
    h->id.a = h->a;
    if (perm != NULL) {
        for (int k = 0; k < n; k++) perm_in[perm[k]] = k + 1; /* position of unknown perm[k] */
        h->id.perm_in = perm_in;
    }
    h->id.job = 1;
    dmumps_c(&h->id);
    h->id.perm_in = NULL;
    free(perm_in);
    return h;
}

/*
 * Factorise the values a (in the pattern's order). Returns INFOG(1): 0 on
 * success, < 0 on an error (-10: numerically singular). A shortage of
 * working memory is retried with twice the relaxation, up to 4 times.
 */
int fsm_factor(fsm_handle *h, const double *a) {
    memcpy(h->a, a, sizeof(double) * (size_t)h->nnz);
    h->factorised = 0;
    for (int attempt = 0; attempt < 5; attempt++) {
        h->id.job = 2;
        dmumps_c(&h->id);
        int err = h->id.INFOG(1);
        if (err != -8 && err != -9 && err != -14 && err != -15 && err != -17 && err != -20) break;
        h->id.ICNTL(14) = 2 * (h->id.ICNTL(14) > 0 ? h->id.ICNTL(14) : 20);
    }
    if (h->id.INFOG(1) >= 0) h->factorised = 1;
    return h->id.INFOG(1);
}

/* Solve with the last factors, rhs (length n) overwritten by the solution. Returns INFOG(1). */
int fsm_solve(fsm_handle *h, double *rhs) {
    if (!h->factorised) return -3;
    h->id.nrhs = 1;
    h->id.lrhs = h->id.n;
    h->id.rhs = rhs;
    h->id.job = 3;
    dmumps_c(&h->id);
    return h->id.INFOG(1);
}
