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

"""ARX regressor, recursive estimators and model validation (no ROS imports)."""

from servo_ident.estimation.adf import AWRLS
from servo_ident.estimation.base import Estimator, Update
from servo_ident.estimation.batch import BatchResult, run_batch
from servo_ident.estimation.kalman import KalmanRW
from servo_ident.estimation.methods import (estimator_class, estimator_options,
                                            make_estimator, method_options, METHODS)
from servo_ident.estimation.ngrad import NormalisedGradient
from servo_ident.estimation.regressor import ArxHistory, ArxStructure, regression_matrix
from servo_ident.estimation.rls import RLS
from servo_ident.estimation.validation import compare_orders, validate_model  # noqa: F401
from servo_ident.estimation.window import WindowLS
from servo_ident.estimation.wrls import WRLS

__all__ = [
    'ArxHistory', 'ArxStructure', 'AWRLS', 'BatchResult', 'Estimator', 'KalmanRW',
    'estimator_class', 'estimator_options', 'make_estimator', 'method_options', 'METHODS',
    'NormalisedGradient', 'regression_matrix',
    'RLS', 'run_batch', 'Update', 'WindowLS', 'WRLS',
]
