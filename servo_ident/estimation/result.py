# Copyright 2026 servo_ident developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""The rows a batch run returns (shared by the Python and the compiled engine)."""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BatchResult:
    """
    One row per :class:`~servo_ident.estimation.base.Update` of a :func:`run_batch` call.

    Attributes
    ----------
    k : ndarray of int, shape (N,)
        Sample index of each update's target.
    theta : ndarray, shape (N, n_params)
        Estimate after each update.
    lam : ndarray, shape (N,)
        Forgetting factor of each update.
    error : ndarray, shape (N,)
        A-priori prediction error of each update.

    """

    k: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    error: np.ndarray

    def __len__(self) -> int:
        return int(self.k.size)
