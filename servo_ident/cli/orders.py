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

"""``servo-ident orders``: batch least-squares ARX fits of several orders compared."""

from pathlib import Path

from servo_ident.cli.options import (add_data_args, add_structure_args, add_test_args,
                                     check_test_args, int_at_least, orders_list)
from servo_ident.cli.output import plot, write_json
from servo_ident.cli.records import (compare, load_record, orders_table, shift_rows,
                                     source_dict, split_index)


def add_parser(verbs) -> None:
    """Add the verb to the sub-parsers ``verbs``."""
    p = verbs.add_parser(
        'orders', help='compare model orders n = 1..N',
        description='Fit ARX(n, n, d) for each order by batch least squares on the samples '
                    '[start, split) and validate on [split, stop): one-step RMS, simulation '
                    'RMS, FIT, AIC, FPE and the residual whiteness verdict per order.')
    add_data_args(p)
    add_structure_args(p, 0, 0, 0, orders_only=True)
    g = p.add_argument_group('orders')
    g.add_argument('--max-order', type=int_at_least(1), default=4, metavar='N',
                   help='compare n = 1..N (default 4)')
    g.add_argument('--orders', type=orders_list, metavar='N1,N2',
                   help='explicit comma list of orders (overrides --max-order)')
    g.add_argument('--split', type=int_at_least(1), metavar='K',
                   help='first validation sample (file index; default: middle of the range)')
    add_test_args(p)
    g = p.add_argument_group('output')
    g.add_argument('--plot', metavar='PNG', help='write the comparison figure')
    g.add_argument('--json', metavar='FILE', help='write the table as JSON')
    p.set_defaults(func=run)


def run(args) -> int:
    """Run ``servo-ident orders``."""
    check_test_args(args)
    orders = args.orders or list(range(1, args.max_order + 1))
    full, rec = load_record(args)
    split = split_index(args, rec)
    rows = compare(args, rec, split, orders)
    print(f'{rec.source}: {rec.y_name} from {rec.u_name}; batch LS ARX(n, n, d={args.delay}) '
          f'on samples {rec.offset}..{split - 1}, validation on {split}..'
          f'{rec.offset + len(rec) - 1}')
    print(orders_table(rows))
    best = min(rows, key=lambda r: r.aic)
    print(f'minimum AIC at n = {best.order}; whiteness verdicts use the validation residuals '
          f'and {args.max_lag} lags')
    if args.plot:
        from servo_ident import report
        plot(report.plot_orders, rows, args.plot,
             title=f'Order comparison on {Path(rec.source).name}: batch LS ARX(n, n, '
                   f'd={args.delay}) on samples {rec.offset}..{split - 1}, residuals on '
                   f'{split}..{rec.offset + len(rec) - 1}')
    if args.json:
        write_json(args.json, {'command': 'orders', 'data': source_dict(rec),
                               'split': split, 'orders': shift_rows(rows, rec.offset)})
    return 0
