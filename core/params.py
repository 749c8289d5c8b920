"""``Configurable``: a plugin's parameters declared once, as a pydantic model.

A plugin class sets ``Params`` to a pydantic model (``extra="forbid"``, every
field with a default and a description) and writes no ``__init__`` of its own::

    class Checkerboard(Configurable, WorldSource):
        class Params(BaseModel, extra="forbid"):
            size: int = Field(256, ge=8, description="map side in pixels")

        def load(self) -> World: ...

``Checkerboard(size=64)`` then validates its keyword arguments against
``Params`` exactly as a config's ``world.params`` is validated (both by
:func:`novelmap.validation.validate_model`: one ``UserError`` line per
problem, e.g. ``Checkerboard.size: expected an integer >= 8, got 4``),
stores each parameter as an attribute of the same name and calls
``_after_init()`` for state derived from them. The class's signature
(``inspect.signature``, ``help``) lists the parameters with their defaults;
``get_params``, ``set_params``, ``clone`` and ``repr`` follow scikit-learn.
The registry takes ``Params`` as the plugin's params model, so the model, the
constructor and ``novelmap plugins`` cannot drift apart.
"""

from __future__ import annotations

import copy
import inspect
from typing import Any, ClassVar, Self

from pydantic import BaseModel, ConfigDict
from pydantic.fields import FieldInfo

from novelmap.validation import validate_model


class NoParams(BaseModel):
    """For plugins without parameters."""

    model_config = ConfigDict(extra="forbid")


class Configurable:
    """Base of plugin classes whose parameters are the fields of ``Params``.

    Parameters are keyword-only. Subclasses put derived state in
    ``_after_init`` (run after construction and after ``set_params``), never in
    an ``__init__`` of their own; fitted state keeps going into attributes
    ending in ``_``.
    """

    #: The parameters: a pydantic model that forbids extra keys.
    Params: ClassVar[type[BaseModel]] = NoParams

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        model = cls.Params
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            raise TypeError(f"{cls.__name__}.Params must be a pydantic model, got {model!r}")
        if model.model_config.get("extra") != "forbid":
            raise TypeError(f"{cls.__name__}.Params must forbid extra keys (extra='forbid')")
        clash = sorted(set(model.model_fields) & set(dir(Configurable)))
        if clash:
            raise TypeError(f"{cls.__name__}.Params: field names {clash} are Configurable's")
        if "__init__" not in vars(cls):
            cls.__signature__ = _signature(model)  # type: ignore[attr-defined]

    def __init__(self, **params: Any) -> None:
        self._assign(_validated(type(self), params))

    def _after_init(self) -> None:
        """Derived state and checks beyond ``Params`` (run after every assignment)."""

    def _assign(self, values: dict[str, Any]) -> None:
        for name, value in values.items():
            setattr(self, name, value)
        self._after_init()

    # -- scikit-learn style ------------------------------------------------------------
    def get_params(self, deep: bool = False) -> dict[str, Any]:
        """The parameters by name, as ``Params`` names them; with ``deep``, the
        parameters of parameters that are themselves ``Configurable`` too, as
        ``name__inner``."""
        out: dict[str, Any] = {}
        for name in type(self).Params.model_fields:
            value = getattr(self, name)
            out[name] = value
            if deep and isinstance(value, Configurable):
                out.update({f"{name}__{k}": v for k, v in value.get_params(deep=True).items()})
        return out

    def set_params(self, **params: Any) -> Self:
        """Change some parameters, validated together with the others; return self.

        Nothing changes when a value is refused (a ``UserError``, as at construction).
        """
        before = self.get_params()
        values = _validated(type(self), {**before, **params})
        try:
            self._assign(values)
        except BaseException:
            for name, value in before.items():
                setattr(self, name, value)
            self._after_init()
            raise
        return self

    def clone(self) -> Self:
        """A new, unfitted instance with the same parameters."""
        return type(self)(**copy.deepcopy(self.get_params()))

    def __repr__(self) -> str:
        fields = type(self).Params.model_fields
        shown = [
            f"{name}={value!r}"
            for name, value in self.get_params().items()
            if fields[name].is_required() or value != _default(fields[name])
        ]
        return f"{type(self).__name__}({', '.join(shown)})"


def clone(obj: Any) -> Any:
    """An unfitted copy of ``obj`` built from its ``get_params()`` (any scikit-learn
    style object; a ``TypeError`` for one without ``get_params``)."""
    if isinstance(obj, Configurable):
        return obj.clone()
    get_params = getattr(obj, "get_params", None)
    if not callable(get_params):
        raise TypeError(f"cannot clone {type(obj).__name__}: it has no get_params()")
    return type(obj)(**copy.deepcopy(get_params()))


def _default(field: FieldInfo) -> Any:
    return field.get_default(call_default_factory=True)


def _signature(model: type[BaseModel]) -> inspect.Signature:
    """Keyword-only parameters with the model's defaults and annotations."""
    return inspect.Signature(
        [
            inspect.Parameter(
                name,
                inspect.Parameter.KEYWORD_ONLY,
                default=inspect.Parameter.empty if field.is_required() else _default(field),
                annotation=field.annotation,
            )
            for name, field in model.model_fields.items()
        ]
    )


def _validated(cls: type[Configurable], params: dict[str, Any]) -> dict[str, Any]:
    """``params`` checked against ``cls.Params`` as the config checks plugin params
    (:func:`novelmap.validation.validate_model`), with the defaults filled in; a
    ``UserError`` with one line per problem."""
    model = validate_model(cls.Params, params, prefix=(cls.__name__,), unknown="parameter")
    return model.model_dump()
