# Per-particle neighbour lists built once per substep from warp hash grids (count, exclusive scan,
# fill) with the volume-weighted kernel gradients V_j grad W_ij, so iterative solvers never re-query.
from __future__ import annotations

import warp as wp

from .kernels import kernel_grad, kernel_w


@wp.kernel
def count_neighbours(fgrid: wp.uint64, x: wp.array(dtype=wp.vec3), bgrid: wp.uint64, xb: wp.array(dtype=wp.vec3),
                     nb: int, support: float, count_f: wp.array(dtype=wp.int32), count_b: wp.array(dtype=wp.int32)):
    """count_f[i] = fluid neighbours j != i with |x_i - x_j| < support; count_b[i] the boundary ones."""
    i = wp.tid()
    xi = x[i]
    n = int(0)
    j = int(0)
    q = wp.hash_grid_query(fgrid, xi, support)
    while wp.hash_grid_query_next(q, j):
        if j != i and wp.length(xi - x[j]) < support:
            n += 1
    count_f[i] = n
    m = int(0)
    if nb > 0:
        qb = wp.hash_grid_query(bgrid, xi, support)
        while wp.hash_grid_query_next(qb, j):
            if wp.length(xi - xb[j]) < support:
                m += 1
    count_b[i] = m


@wp.kernel
def fill_neighbours(fgrid: wp.uint64, x: wp.array(dtype=wp.vec3), bgrid: wp.uint64, xb: wp.array(dtype=wp.vec3),
                    vol: wp.array(dtype=float), nb: int, fluid_volume: float, support: float, kind: int,
                    start_f: wp.array(dtype=wp.int32), start_b: wp.array(dtype=wp.int32),
                    nbr_f: wp.array(dtype=wp.int32), grad_f: wp.array(dtype=wp.vec3),
                    nbr_b: wp.array(dtype=wp.int32), grad_b: wp.array(dtype=wp.vec3),
                    density_ratio: wp.array(dtype=float)):
    """Neighbour indices and V_j grad W(x_i - x_j) (1/m; V_j = m/rho0 for fluid, the Akinci volume V_b
    for boundary), in the order count_neighbours counted them; density_ratio[i] = rho_i / rho0 =
    V W(0) + sum_j V W_ij + sum_b V_b W_ib (the same summation density as sph.density_pressure)."""
    i = wp.tid()
    xi = x[i]
    s = float(0.0)
    k = start_f[i]
    j = int(0)
    q = wp.hash_grid_query(fgrid, xi, support)
    while wp.hash_grid_query_next(q, j):
        d = xi - x[j]
        r = wp.length(d)
        if r < support:
            s += fluid_volume * kernel_w(r, support, kind)
            if j != i:
                nbr_f[k] = j
                grad_f[k] = fluid_volume * kernel_grad(d, r, support, kind)
                k += 1
    if nb > 0:
        k = start_b[i]
        qb = wp.hash_grid_query(bgrid, xi, support)
        while wp.hash_grid_query_next(qb, j):
            d = xi - xb[j]
            r = wp.length(d)
            if r < support:
                s += vol[j] * kernel_w(r, support, kind)
                nbr_b[k] = j
                grad_b[k] = vol[j] * kernel_grad(d, r, support, kind)
                k += 1
    density_ratio[i] = s


class NeighbourLists:
    """Fluid-fluid and fluid-boundary neighbour lists of n particles on one device.

    After `build(x, xb, vol)`: start_f, count_f (n,) int32 and nbr_f, grad_f (total,) give particle i's
    fluid neighbours nbr_f[start_f[i] : start_f[i] + count_f[i]] with V_j grad W_ij (1/m); the same
    for boundary neighbours (start_b, count_b, nbr_b, grad_b), and density_ratio (n,) = rho/rho0.
    Capacities grow by 1.5x when exceeded (one host read of the totals per build)."""

    def __init__(self, n: int, fgrid: wp.HashGrid, bgrid: wp.HashGrid, nb: int, fluid_volume: float, support: float,
                 kind: int, device):
        self.n, self.fgrid, self.bgrid, self.nb = n, fgrid, bgrid, nb
        self.fluid_volume, self.support, self.kind, self.device = fluid_volume, support, kind, device
        z = dict(dtype=wp.int32, device=device)
        self.count_f, self.count_b = wp.zeros(n, **z), wp.zeros(n, **z)
        self.start_f, self.start_b = wp.zeros(n, **z), wp.zeros(n, **z)
        self.density_ratio = wp.zeros(n, dtype=float, device=device)
        self._alloc_f(40 * n)
        self._alloc_b(max(1, 16 * n))

    def _alloc_f(self, cap):
        self.cap_f = int(cap)
        self.nbr_f = wp.zeros(self.cap_f, dtype=wp.int32, device=self.device)
        self.grad_f = wp.zeros(self.cap_f, dtype=wp.vec3, device=self.device)

    def _alloc_b(self, cap):
        self.cap_b = int(cap)
        self.nbr_b = wp.zeros(self.cap_b, dtype=wp.int32, device=self.device)
        self.grad_b = wp.zeros(self.cap_b, dtype=wp.vec3, device=self.device)

    def build(self, x: wp.array, xb: wp.array, vol: wp.array) -> None:
        """Rebuild the fluid hash grid at x and the lists (the boundary grid must be current)."""
        dev = self.device
        self.fgrid.build(x, self.support)
        wp.launch(count_neighbours, dim=self.n, inputs=[self.fgrid.id, x, self.bgrid.id, xb, self.nb, self.support,
                                                         self.count_f, self.count_b], device=dev)
        wp.utils.array_scan(self.count_f, self.start_f, inclusive=False)
        wp.utils.array_scan(self.count_b, self.start_b, inclusive=False)
        last = slice(self.n - 1, self.n)  # only the last entries travel to the host
        ends = [int(self.start_f[last].numpy()[0] + self.count_f[last].numpy()[0]),
                int(self.start_b[last].numpy()[0] + self.count_b[last].numpy()[0])]
        if ends[0] > self.cap_f:
            self._alloc_f(1.5 * ends[0])
        if ends[1] > self.cap_b:
            self._alloc_b(1.5 * ends[1])
        wp.launch(fill_neighbours, dim=self.n,
                  inputs=[self.fgrid.id, x, self.bgrid.id, xb, vol, self.nb, self.fluid_volume, self.support, self.kind,
                          self.start_f, self.start_b, self.nbr_f, self.grad_f, self.nbr_b, self.grad_b,
                          self.density_ratio], device=dev)
