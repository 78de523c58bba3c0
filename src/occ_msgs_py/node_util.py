"""Small helpers the project's ROS 2 nodes share: parameters, QoS profiles, throttling, waiting.

Parameters from a frozen dataclass
----------------------------------
A node's configuration is a frozen dataclass whose fields carry their ROS side in
``dataclasses.field(metadata=...)`` (build them with :func:`param_field`): a description, a
range, constraints in words, and optionally ``derive``, a function of the values read so far that
gives the default when the dataclass default is empty (``camera_info_topics`` follow
``image_topics``). :func:`declare_dataclass` declares every field with a typed
``ParameterDescriptor`` (read-only: a node reads its parameters once, as ros/joint_state_publisher
does), applies overrides, and returns the values; :func:`read_dataclass` builds the frozen
instance. A dataclass owned by a pure module (``FusionParams``) is declared the same way with its
descriptions and ranges passed in ``meta``.

Only :func:`declare_dataclass` and the QoS profiles import rclpy, and only when called: the
module stays importable by pure code and tests (the metadata helpers, :class:`LogThrottle`).
"""

from __future__ import annotations

import dataclasses
import time
import types
import typing
from collections.abc import Callable, Mapping

# -- parameter metadata ---------------------------------------------------------------------------


def param_field(default=dataclasses.MISSING, *, description: str, range=None,
                constraints: str = '', derive: Callable | None = None, default_factory=None):
    """A dataclass field with its ROS parameter metadata.

    Parameters
    ----------
    default : object
        Default value (use tuples for arrays: the dataclass is frozen).
    description : str
        One line for ``ros2 param describe`` (say the unit).
    range : tuple, optional
        ``(low, high)`` or ``(low, high, step)`` for an int or float parameter, inclusive.
    constraints : str
        Further constraints in words.
    derive : callable, optional
        ``derive(values) -> default``, called with the values of the fields declared before this
        one when the declared default is empty.
    """
    meta = {'description': description, 'range': range, 'constraints': constraints,
            'derive': derive}
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class ParamMeta:
    """ROS-side metadata of one field, for dataclasses that do not carry it themselves."""

    description: str
    range: tuple | None = None
    constraints: str = ''
    derive: Callable | None = None


_SCALARS = {bool: 'BOOL', int: 'INTEGER', float: 'DOUBLE', str: 'STRING'}
_ARRAYS = {bool: 'BOOL_ARRAY', int: 'INTEGER_ARRAY', float: 'DOUBLE_ARRAY', str: 'STRING_ARRAY'}


def parameter_type_name(annotation) -> str:
    """The ``rclpy.Parameter.Type`` name for a field annotation (``float`` -> ``DOUBLE``,
    ``tuple[str, ...]`` -> ``STRING_ARRAY``); ValueError for anything else."""
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    origin = typing.get_origin(annotation)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        if len(set(args)) == 1 and args[0] in _ARRAYS:
            return _ARRAYS[args[0]]
    if origin in (typing.Union, types.UnionType):
        raise ValueError(f'optional parameters are not supported ({annotation})')
    raise ValueError(f'no ROS parameter type for {annotation!r}')


def dataclass_parameters(cls, prefix: str = '', meta: Mapping[str, ParamMeta] | None = None):
    """``[(parameter name, field name, type name, default, ParamMeta)]`` for a dataclass, in
    field order. Pure: the tests compare the YAML params file against this."""
    hints = typing.get_type_hints(cls)
    instance_defaults = {}
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            if not instance_defaults:
                instance_defaults = dataclasses.asdict(cls())
            default = instance_defaults[f.name]
        if meta is not None and f.name in meta:
            m = meta[f.name]
        elif 'description' in f.metadata:
            m = ParamMeta(f.metadata['description'], f.metadata.get('range'),
                          f.metadata.get('constraints', ''), f.metadata.get('derive'))
        else:
            m = ParamMeta(f'{cls.__name__}.{f.name}')
        name = f'{prefix}.{f.name}' if prefix else f.name
        out.append((name, f.name, parameter_type_name(hints[f.name]), default, m))
    return out


def _to_field_value(value, annotation):
    """ROS parameter values (lists, array.array) to the dataclass's types (tuples)."""
    if typing.get_origin(annotation) in (tuple, list):
        (item,) = {a for a in typing.get_args(annotation) if a is not Ellipsis}
        return tuple(item(v) for v in value)
    return value


def declare_dataclass(node, cls, prefix: str = '', meta: Mapping[str, ParamMeta] | None = None
                      ) -> dict:
    """Declare one read-only parameter per field of ``cls``; return ``{field: value}``.

    Raises rclpy's ``InvalidParameterValueException`` (out of range) or
    ``InvalidParameterTypeException`` (e.g. ``1`` given for a double) naming the parameter.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    from rclpy.parameter import Parameter

    hints = typing.get_type_hints(cls)
    values = {}
    for name, field_name, type_name, default, m in dataclass_parameters(cls, prefix, meta):
        ptype = getattr(Parameter.Type, type_name)
        if m.derive is not None and (default is None or default == () or default == ''):
            default = m.derive(dict(values))
        descriptor = ParameterDescriptor(description=m.description, type=ptype.value,
                                         additional_constraints=m.constraints, read_only=True)
        if m.range is not None:
            lo, hi, *step = m.range
            if type_name == 'INTEGER':
                descriptor.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi),
                                                         step=int(step[0]) if step else 1)]
            elif type_name == 'DOUBLE':
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(lo), to_value=float(hi),
                    step=float(step[0]) if step else 0.0)]
            else:
                raise ValueError(f'parameter {name}: a range needs an int or float field')
        if type_name.endswith('_ARRAY') and len(default) == 0:
            # rclpy cannot infer an empty list's type: declare it typed and unset.
            param = node.declare_parameter(name, ptype, descriptor)
            value = (param.value if param.type_ != Parameter.Type.NOT_SET else ())
        else:
            value = node.declare_parameter(name, list(default) if isinstance(default, tuple)
                                           else default, descriptor).value
        values[field_name] = _to_field_value(value, hints[field_name])
    return values


def unknown_parameters(node) -> list[str]:
    """Lines naming the parameters given to ``node`` (``--params-file``, ``-p``, overrides)
    that it never declared, each with the closest declared name: ROS ignores them without a
    word, so a misspelt ``lost_treshold`` would silently leave the default in force. Call it
    once every parameter is declared."""
    import difflib

    # rclpy keeps what the node was given in this private attribute and offers no getter
    given = getattr(node, '_parameter_overrides', {}) or {}
    declared = sorted(node.get_parameters_by_prefix(''))
    lines = []
    for name in sorted(given):
        if node.has_parameter(name):
            continue
        close = difflib.get_close_matches(name, declared, n=1, cutoff=0.75)
        hint = f' (did you mean "{close[0]}"?)' if close else ''
        lines.append(f'parameter "{name}" is not a parameter of {node.get_name()}: '
                     f'ignored{hint}')
    return lines


def read_dataclass(node, cls, prefix: str = '', meta: Mapping[str, ParamMeta] | None = None):
    """Declare ``cls``'s parameters on ``node`` and return the frozen instance they make."""
    return cls(**declare_dataclass(node, cls, prefix, meta))


# -- QoS ------------------------------------------------------------------------------------------
def sensor_qos(depth: int = 5):
    """Best effort, volatile, keep last ``depth`` (rclpy's ``qos_profile_sensor_data``): a
    best-effort subscriber matches reliable and best-effort publishers alike."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def latched_qos(depth: int = 1):
    """Reliable, transient local, keep last ``depth``: late joiners get the last message
    (calibration, grid geometry)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def reliable_qos(depth: int = 10):
    """Reliable, volatile, keep last ``depth``: ROS's default, for outputs and diagnostics."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def lossless_qos():
    """Reliable, volatile, keep all: every sample is kept until acknowledged, so a slow
    subscriber slows the publisher down instead of losing messages (offline replay)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


# -- start-up ------------------------------------------------------------------------------------
def publisher_events():
    """Event callbacks for our publishers: none.

    rclpy gives every publisher and subscription two event handlers by default (incompatible
    QoS, incompatible type), and its executor walks every handler of the node on every callback
    it runs: measured on the 2-core machine, each handler adds about 3.7 us and each
    subscription about 4 us to every message the node takes (a node with 40 idle subscriptions:
    660 us a message with the defaults, 362 us without; 200 us with none). The fusion node had
    70 handlers and 26 subscriptions for the 17 messages of a frame set. A subscriber whose
    QoS does not match ours is told on its own side (RViz and Foxglove say so)."""
    from rclpy.event_handler import PublisherEventCallbacks

    return PublisherEventCallbacks(use_default_callbacks=False)


def subscription_events(node=None, topic: str = '', message_lost=None):
    """Event callbacks for a subscription: with ``node``, one warning (naming ``topic``) when a
    publisher's QoS does not match ours, so its messages never arrive; ``message_lost`` when
    given; nothing else (see :func:`publisher_events` for why)."""
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.qos import qos_policy_name_from_kind

    incompatible = None
    if node is not None:
        def incompatible(event):
            node.get_logger().warning(
                f'{topic}: a publisher offers QoS incompatible with this subscription (last '
                f'policy {qos_policy_name_from_kind(event.last_policy_kind)}); its messages do '
                'not arrive')
    return SubscriptionEventCallbacks(incompatible_qos=incompatible, message_lost=message_lost,
                                      use_default_callbacks=False)


def init_ros(args=None) -> None:
    """``rclpy.init(args=args)``, with a user's mistake on the command line as one clear
    ``ValueError`` instead of rcl's traceback: a ``--params-file`` that does not exist, cannot be
    read or is not YAML is named; any other failure of rcl to start says what rcl said."""
    import sys

    import rclpy
    import yaml

    argv = list(sys.argv if args is None else args)
    if '--ros-args' in argv:
        ros_args = argv[argv.index('--ros-args') + 1:]
        for flag, path in zip(ros_args, ros_args[1:], strict=False):
            if flag != '--params-file':
                continue
            try:
                with open(path) as f:
                    yaml.safe_load(f)
            except OSError as exc:
                raise ValueError(f'--params-file {path}: {exc.strerror or exc}') from None
            except yaml.YAMLError as exc:
                what = ' '.join(str(exc).split())
                raise ValueError(f'--params-file {path}: not valid YAML ({what})') from None
    try:
        rclpy.init(args=args)
    except Exception as exc:  # rclpy's RCLError has no public type to catch
        if type(exc).__name__ != 'RCLError':
            raise
        raise ValueError(f'cannot start ROS: {exc}') from None


# -- logging and waiting --------------------------------------------------------------------------
class LogThrottle:
    """Per-key throttle: :meth:`ready` is true at most once per ``period_s`` for each key (a
    topic name), so one bad camera cannot hide another's message, as rclpy's per-call-site
    ``throttle_duration_sec`` would."""

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic):
        self.period_s = float(period_s)
        self._clock = clock
        self._last: dict = {}
        self.suppressed: dict = {}

    def ready(self, key) -> bool:
        now = self._clock()
        last = self._last.get(key)
        if last is None or now - last >= self.period_s:
            self._last[key] = now
            return True
        self.suppressed[key] = self.suppressed.get(key, 0) + 1
        return False

    def take_suppressed(self, key) -> int:
        """How many messages for ``key`` were held back since the last call."""
        return self.suppressed.pop(key, 0)


def wait_for(predicate: Callable[[], bool], timeout: float, executor=None,
             period: float = 0.02) -> bool:
    """Spin ``executor`` (or sleep) until ``predicate()`` is true or ``timeout`` seconds pass on
    the monotonic clock; return the predicate's last value (after rosbag2_py test/common.py)."""
    deadline = time.monotonic() + float(timeout)
    while not predicate():
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return bool(predicate())
        if executor is not None:
            executor.spin_once(timeout_sec=min(period, remaining))
        else:
            time.sleep(min(period, remaining))
    return True


#: How often (s, steady clock) :func:`spin` wakes the executor to look for a SIGINT.
SPIN_WAKE_S = 0.25


def spin(node, executor) -> None:
    """``rclpy.spin(node, executor)``, but the executor wakes every :data:`SPIN_WAKE_S` of
    steady time (a no-op timer), so that a SIGINT always ends it.

    rclpy ends a spin on SIGINT by waking the executor from its C handler. Now and then (about
    one ``occ-mocap run`` in three on the Utrecht recording, before this) a node's SIGINT did
    not wake it: the process sat in ``rcl_wait`` with the signal noted only by Python's own
    handler, whose ``KeyboardInterrupt`` is raised once the main thread runs Python again,
    and it stopped only on the SIGTERM after it. With Python's handler in place of rclpy's the
    same happens every time (``tests/test_node_util.py``). The timer runs Python on the main
    thread four times a second, which raises the pending ``KeyboardInterrupt``; a context shut
    down meanwhile ends the loop, and so does the error of a wait set or the timer made while
    rclpy shut it down. Steady time: a sim-time timer stops with the ``/clock``.
    """
    from rclpy.clock import Clock, ClockType

    timer = None
    try:
        executor.add_node(node)
        while executor.context.ok():
            try:
                if timer is None:   # here: a SIGINT may shut the context down before it
                    timer = node.create_timer(SPIN_WAKE_S, lambda: None,
                                              clock=Clock(clock_type=ClockType.STEADY_TIME))
                executor.spin_once()
            except Exception as exc:
                # rclpy's SIGINT handler shuts the context down on a thread of its own: a wait
                # set (or the timer) made just then fails (RCLError: the context is not
                # valid). That is the end of the spin, not an error (seen with SIGINT ignored
                # by Python, as in a background job: no KeyboardInterrupt comes first)
                if executor.context.ok() or type(exc).__name__ != 'RCLError':
                    raise
    finally:
        executor.remove_node(node)
        if timer is not None:
            node.destroy_timer(timer)


def finish(node, executor=None) -> None:
    """``node.destroy_node()`` (when there is a node), ``rclpy.try_shutdown()`` and
    ``executor.shutdown()`` (when there is one: the nodes build theirs before the node, and
    this does for it what the context's shutdown does for rclpy's global executor) at the end
    of a node's ``main()``, proof against the SIGINT that ended its spin.

    On SIGINT rclpy's handler shuts the context down (``rclpy.spin`` returns through
    ``ExternalShutdownException``) and also hands the signal on to Python's handler, whose
    ``KeyboardInterrupt`` may come a moment later: inside this clean-up it would escape
    ``main()`` and the process would die of SIGINT (exit status -2; seen now and then in
    ``tests/test_ros_workspace.py``). So SIGINT is ignored first (a KeyboardInterrupt that comes
    while that is being set is caught and the setting done again), then the node is destroyed.
    SIGINT stays ignored: this is for the end of a node process's ``main()`` (the nodes' mains
    run as processes of their own; a caller that goes on must restore its handler).
    """
    import signal

    import rclpy

    for _ in range(10):
        try:
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            break
        except KeyboardInterrupt:
            continue
        except ValueError:        # not the main thread: nothing to ignore it from
            break
    if node is not None:
        node.destroy_node()
    rclpy.try_shutdown()
    if executor is not None:
        executor.shutdown()
