"""Word lists for generated schemas: entity names, column names by kind, and category and label values.

Column and table names are camelCase or PascalCase the way application schemas spell them, so that
folding (PostgreSQL lower-cases unquoted names) matters. Values are lower-case letters and digits only:
their sort order is then the same under every collation (PostgreSQL's ``en_US`` ignores spaces and
punctuation, the C collation does not), so MIN over a text column agrees across engines and databases.
No name is a reserved word on either engine (a few, like ``comments``, are unreserved keywords: legal names).
"""

from __future__ import annotations

# (singular, plural) of entities a user's database holds.
ENTITIES: tuple[tuple[str, str], ...] = (
    ("user", "users"), ("post", "posts"), ("comment", "comments"), ("badge", "badges"), ("vote", "votes"),
    ("tag", "tags"), ("customer", "customers"), ("product", "products"), ("supplier", "suppliers"),
    ("store", "stores"), ("employee", "employees"), ("invoice", "invoices"), ("payment", "payments"),
    ("shipment", "shipments"), ("device", "devices"), ("account", "accounts"), ("category", "categories"),
    ("review", "reviews"), ("warehouse", "warehouses"), ("campaign", "campaigns"), ("click", "clicks"),
    ("subscription", "subscriptions"), ("ticket", "tickets"), ("agent", "agents"), ("project", "projects"),
    ("task", "tasks"), ("team", "teams"), ("message", "messages"), ("playlist", "playlists"),
    ("track", "tracks"), ("artist", "artists"), ("album", "albums"), ("course", "courses"),
    ("lesson", "lessons"), ("student", "students"), ("vehicle", "vehicles"), ("trip", "trips"),
    ("driver", "drivers"), ("listing", "listings"), ("booking", "bookings"), ("host", "hosts"),
)  # fmt: skip

# Attribute column names by kind (see schema.ColumnKind).
CATEGORY_NAMES = (
    "status", "tier", "channel", "region", "country", "category", "platform", "plan", "segment",
    "source", "color", "priority", "currency", "deviceType", "postType", "accountStatus", "signupChannel",
    "homeRegion", "billingPlan", "userTier", "sizeClass", "paymentMethod", "shippingMode", "ratingBand",
)  # fmt: skip
LABEL_NAMES = ("displayName", "title", "handle", "sku", "slug", "nickName", "headline", "websiteUrl", "code")
COUNT_NAMES = (
    "score", "viewCount", "answerCount", "quantity", "upVotes", "downVotes", "loginCount", "clickCount",
    "favoriteCount", "itemCount", "retryCount", "seatCount", "pageViews",
)  # fmt: skip
MEASURE_NAMES = ("price", "rating", "amount", "weightKg", "balance", "discount", "latencyMs", "totalCost", "taxRate")
MOMENT_NAMES = ("createdOn", "closedOn", "lastSeenOn", "shippedOn", "creationDate", "lastEditDate", "dueDate")
FLAG_NAMES = ("isActive", "isVerified", "isDeleted", "hasImage", "isPremium", "isPublic", "wasRefunded")
# Suffixes of a column that another category column determines (homeRegion -> homeRegionGroup).
DERIVED_SUFFIXES = ("Group", "Class", "Family", "Bucket")

# Category values; a column with more categories than words numbers the extra ones (amber2, ...).
CATEGORY_WORDS = (
    "active", "pending", "closed", "gold", "silver", "bronze", "north", "south", "east", "west", "web",
    "mobile", "email", "retail", "partner", "organic", "amber", "cobalt", "crimson", "jade", "ivory",
    "onyx", "basic", "plus", "premium", "trial", "urgent", "normal", "low", "high", "small", "medium",
    "large", "berlin", "lisbon", "osaka", "quito", "dakar", "oslo", "lima",
)  # fmt: skip
# Label values are a word and a number (quietfox482): LIKE on the word selects a Zipf-sized share.
LABEL_WORDS = (
    "quiet", "brave", "lucky", "rapid", "sunny", "misty", "golden", "silent", "clever", "wild", "tiny",
    "grand", "fox", "owl", "river", "stone", "maple", "comet", "harbor", "falcon", "meadow", "ember",
    "pixel", "orbit", "canyon", "willow", "breeze", "summit", "lantern", "thunder",
)  # fmt: skip

# Words an alias must not be (the initials of orderNotes are `on`).
RESERVED = frozenset(
    ("all", "and", "any", "as", "asc", "at", "by", "case", "cast", "do", "else", "end", "for", "from", "if", "in",
     "into", "is", "join", "left", "like", "not", "null", "of", "off", "on", "only", "or", "over", "some", "then",
     "to", "top", "true", "false", "user", "when", "with")
)  # fmt: skip
