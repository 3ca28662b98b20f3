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

"""
Adaptation studies: reproducible experiments behind the estimator and order choices.

Each study is a module runnable as ``python -m servo_ident.studies.<name> --out DIR`` that
prints a table and writes ``DIR/results.json`` and PNG figures (README, "Adaptation
studies"). No ROS imports.

* :mod:`servo_ident.studies.awrls` - AWRLS settings against RLS and WRLS on the measured
  data and on the simulated stand with a parameter jump;
* :mod:`servo_ident.studies.orders` - ARX order 2 against 3 on the stand: excitation,
  decimation and sensor noise.
"""
