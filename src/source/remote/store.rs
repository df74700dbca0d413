//! The object stores remote reads go through: one per bucket or host, their HTTP client
//! (timeouts, and redirects kept to the host asked unless the user allows another), and
//! the runtime their futures run on.

use std::collections::{BTreeSet, HashMap};
use std::io;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use std::pin::Pin;
use std::task::{Context, Poll};

use bytes::Bytes;
use object_store::client::{
    HttpClient, HttpConnector, HttpError, HttpRequest, HttpResponse, HttpResponseBody, HttpService,
};
use object_store::ObjectStore;

/// Environment variable overriding the endpoint `gs://` is read through.
pub const GCS_ENDPOINT_ENV: &str = "OPENX_SOUND_GCS_ENDPOINT";
/// Environment variable listing the hosts (`host` or `host:port`, comma-separated, or `*`)
/// a store may redirect reads to; redirects anywhere else are refused.
pub const ALLOW_REDIRECTS_ENV: &str = "OPENX_SOUND_ALLOW_REDIRECTS";
/// How the error of a refused redirect begins.
const REDIRECT_REFUSED: &str = "redirect to another host refused";

/// One store and the key of an object in it.
pub(super) struct Target {
    pub(super) store: Arc<dyn ObjectStore>,
    pub(super) key: object_store::path::Path,
}

pub(super) fn runtime() -> io::Result<&'static tokio::runtime::Runtime> {
    static RT: OnceLock<Result<tokio::runtime::Runtime, String>> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("openx-sound-remote")
            .enable_all()
            .build()
            .map_err(|e| e.to_string())
    })
    .as_ref()
    .map_err(|e| io::Error::other(format!("cannot start the object-store runtime: {e}")))
}

fn retry_config() -> object_store::RetryConfig {
    object_store::RetryConfig {
        backoff: object_store::BackoffConfig {
            init_backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(5),
            base: 2.0,
        },
        max_retries: 6,
        retry_timeout: Duration::from_secs(120),
    }
}

fn client_options(allow_http: bool) -> object_store::ClientOptions {
    // Timeouts and redirects are set by [`Connector`], which builds the client.
    object_store::ClientOptions::new().with_allow_http(allow_http)
}

/// The store for `url` (one per bucket or host, built once) and the object's key.
pub(super) fn target(url: &str) -> io::Result<Target> {
    static STORES: OnceLock<Mutex<HashMap<String, Arc<dyn ObjectStore>>>> = OnceLock::new();
    let bad = |m: &str| io::Error::new(io::ErrorKind::InvalidInput, format!("{url}: {m}"));
    let (scheme, rest) = url.split_once("://").ok_or_else(|| bad("not a URL"))?;
    let (authority, key) = rest.split_once('/').unwrap_or((rest, ""));
    if authority.is_empty() {
        return Err(bad("no bucket or host"));
    }
    let store_id = format!("{scheme}://{authority}");
    let mut stores = STORES
        .get_or_init(Default::default)
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let store = match stores.get(&store_id) {
        Some(s) => s.clone(),
        None => {
            let s = build_store(scheme, authority).map_err(|e| bad(&e.to_string()))?;
            stores.insert(store_id, s.clone());
            s
        }
    };
    Ok(Target {
        store,
        key: object_store::path::Path::from(key),
    })
}

fn build_store(scheme: &str, authority: &str) -> object_store::Result<Arc<dyn ObjectStore>> {
    let http = |base: String| -> object_store::Result<Arc<dyn ObjectStore>> {
        let allow_http = base.starts_with("http://");
        Ok(Arc::new(
            object_store::http::HttpBuilder::new()
                .with_url(base)
                .with_http_connector(Connector)
                .with_retry(retry_config())
                .with_client_options(client_options(allow_http))
                .build()?,
        ))
    };
    match scheme {
        "gs" => {
            let endpoint = std::env::var(GCS_ENDPOINT_ENV)
                .unwrap_or_else(|_| "https://storage.googleapis.com".into());
            http(format!("{}/{authority}", endpoint.trim_end_matches('/')))
        }
        "s3" => {
            let mut b = object_store::aws::AmazonS3Builder::from_env()
                .with_bucket_name(authority)
                .with_retry(retry_config())
                .with_http_connector(Connector);
            let endpoint = std::env::var("AWS_ENDPOINT_URL_S3")
                .or_else(|_| std::env::var("AWS_ENDPOINT_URL"))
                .or_else(|_| std::env::var("AWS_ENDPOINT"))
                .ok();
            let allow_http = endpoint
                .as_deref()
                .is_some_and(|e| e.starts_with("http://"));
            if let Some(e) = endpoint {
                // A custom endpoint (MinIO, moto, a mirror) addresses buckets by path.
                b = b.with_endpoint(e).with_virtual_hosted_style_request(false);
            }
            Ok(Arc::new(
                b.with_client_options(client_options(allow_http)).build()?,
            ))
        }
        _ => http(format!("{scheme}://{authority}")),
    }
}

pub(super) fn io_error(url: &str, what: &str, e: object_store::Error) -> io::Error {
    let kind = match e {
        object_store::Error::NotFound { .. } => io::ErrorKind::NotFound,
        object_store::Error::Precondition { .. } => io::ErrorKind::InvalidData,
        _ => io::ErrorKind::Other,
    };
    io::Error::new(kind, format!("{what} {url}: {e}"))
}

/// The HTTP client of every store: object_store's own follows any redirect reqwest would
/// (ten hops, any host), so a server could send every shard read to a host the user never
/// named. This one follows a redirect only within the origin asked, or to a host the user
/// allows in `OPENX_SOUND_ALLOW_REDIRECTS`, and says so once per pair of hosts.
#[derive(Debug)]
struct Connector;

impl HttpConnector for Connector {
    fn connect(&self, options: &object_store::ClientOptions) -> object_store::Result<HttpClient> {
        let allow_http = options
            .get_config_value(&object_store::ClientConfigKey::AllowHttp)
            .is_some_and(|v| v == "true");
        let client = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(10))
            // No cap on a whole request: a slow, steady body is the stall check's to judge
            // (get.rs), and a read that makes no progress for this long is dropped.
            .read_timeout(Duration::from_secs(120))
            .https_only(!allow_http)
            .redirect(reqwest::redirect::Policy::custom(redirect))
            .build()
            .map_err(|e| object_store::Error::Generic {
                store: "HTTP",
                source: Box::new(e),
            })?;
        Ok(HttpClient::new(Bounded(client)))
    }
}

/// Most bytes of an error answer's body kept: enough for any store's error document.
const ERROR_BODY_LIMIT: u64 = 64 << 10;

/// The client with every answer's body reported without a size and an error answer's body
/// cut at `ERROR_BODY_LIMIT`: object_store collects an error body into a buffer sized by
/// its Content-Length, so a server answering 416 with `Content-Length: 1 TiB` would abort
/// the process on that allocation (found by tests/fuzz.rs).
#[derive(Debug)]
struct Bounded(reqwest::Client);

#[async_trait::async_trait]
impl HttpService for Bounded {
    async fn call(&self, req: HttpRequest) -> Result<HttpResponse, HttpError> {
        let (parts, body) = self.0.call(req).await?.into_parts();
        let left = if parts.status.is_success() {
            u64::MAX
        } else {
            ERROR_BODY_LIMIT
        };
        let body = HttpResponseBody::new(Capped { inner: body, left });
        Ok(HttpResponse::from_parts(parts, body))
    }
}

/// A body that ends after `left` bytes and gives no size hint.
struct Capped {
    inner: HttpResponseBody,
    left: u64,
}

impl http_body::Body for Capped {
    type Data = Bytes;
    type Error = HttpError;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, HttpError>>> {
        if self.left == 0 {
            return Poll::Ready(None);
        }
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        match polled {
            Poll::Ready(Some(Ok(frame))) => match frame.into_data() {
                Ok(mut data) => {
                    if data.len() as u64 > self.left {
                        data.truncate(self.left as usize);
                    }
                    self.left -= data.len() as u64;
                    Poll::Ready(Some(Ok(http_body::Frame::data(data))))
                }
                Err(frame) => Poll::Ready(Some(Ok(frame))),
            },
            other => other,
        }
    }
}

/// `scheme://host:port` of a URL: a different port is a different server.
fn origin(u: &reqwest::Url) -> String {
    format!(
        "{}://{}:{}",
        u.scheme(),
        u.host_str().unwrap_or(""),
        u.port_or_known_default().unwrap_or(0)
    )
}

fn redirect(attempt: reqwest::redirect::Attempt<'_>) -> reqwest::redirect::Action {
    if attempt.previous().len() > 10 {
        return attempt.error("more than 10 redirects");
    }
    let Some(first) = attempt.previous().first() else {
        return attempt.follow();
    };
    let (from, to) = (origin(first), origin(attempt.url()));
    if from == to {
        return attempt.follow();
    }
    let host = attempt.url().host_str().unwrap_or("").to_string();
    let with_port = attempt
        .url()
        .port()
        .map_or(host.clone(), |p| format!("{host}:{p}"));
    if redirect_allowed(&host, &with_port) {
        static SAID: OnceLock<Mutex<BTreeSet<(String, String)>>> = OnceLock::new();
        let new = SAID
            .get_or_init(Default::default)
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert((from.clone(), to.clone()));
        if new {
            // Even when quiet: where the bytes come from is the user's to know.
            eprintln!(
                "warning: {from} redirects reads to {to}; following ({ALLOW_REDIRECTS_ENV} allows it)"
            );
        }
        return attempt.follow();
    }
    let message = format!(
        "{REDIRECT_REFUSED}: {from} sent {} to {to}; set {ALLOW_REDIRECTS_ENV}={with_port} to allow it",
        attempt.url().path()
    );
    *last_refusal().lock().unwrap_or_else(|e| e.into_inner()) = Some(message.clone());
    attempt.error(message)
}

fn last_refusal() -> &'static Mutex<Option<String>> {
    static LAST: OnceLock<Mutex<Option<String>>> = OnceLock::new();
    LAST.get_or_init(Default::default)
}

/// The refusal behind `e` when it is a redirect this client refused: reqwest's error says
/// only "error following redirect", so the policy keeps what it refused and why.
pub(super) fn refused_redirect(e: &object_store::Error) -> Option<String> {
    let text = e.to_string();
    if !text.contains("error following redirect") {
        return None;
    }
    last_refusal()
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .clone()
}

/// Whether `OPENX_SOUND_ALLOW_REDIRECTS` names `host` (any port) or `host:port`, or is `*`.
fn redirect_allowed(host: &str, with_port: &str) -> bool {
    std::env::var(ALLOW_REDIRECTS_ENV).is_ok_and(|v| {
        v.split(',')
            .map(str::trim)
            .any(|a| a == "*" || a == host || a == with_port)
    })
}
